"""Compare the estimator outputs of two bags bit for bit (live recording vs offline replay).

Per stamp, the decoded float values (and frame_id) of ``/satphase/attitude``,
``/satphase/body_momentum``, ``/satphase/angular_velocity`` and
``/satphase/attitude_residual``; per loop (``/satphase/loop_phase``) and per loop check
(``/satphase/loop_check``), the stamp and the key/value strings of its status (lossless
``repr`` floats). No rclpy needed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_ATTITUDE_RESIDUAL,
                                  TOPIC_BODY_MOMENTUM, TOPIC_LOOP_CHECK, TOPIC_LOOP_PHASE,
                                  decode_attitude_residual, decode_diagnostic_array,
                                  decode_quaternion_stamped, decode_vector3_stamped)
from satphase.io.reader import open_bag

__all__ = ['STATE_TOPICS', 'Comparison', 'Outputs', 'compare_bags', 'compare_outputs',
           'read_outputs']

STATE_TOPICS = (TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM, TOPIC_ANGULAR_VELOCITY)
#: Topics with one message per stamp: the states and the attitude residuals.
_STAMPED_TOPICS = STATE_TOPICS + (TOPIC_ATTITUDE_RESIDUAL,)
_STATUS_TOPICS = (TOPIC_LOOP_PHASE, TOPIC_LOOP_CHECK)
_DECODERS = {TOPIC_ATTITUDE: decode_quaternion_stamped,
             TOPIC_BODY_MOMENTUM: decode_vector3_stamped,
             TOPIC_ANGULAR_VELOCITY: decode_vector3_stamped,
             TOPIC_ATTITUDE_RESIDUAL: decode_attitude_residual}


@dataclass
class Outputs:
    """Estimator outputs of one bag: stamp -> (frame_id, values) per state topic (and the
    attitude residuals); loops and loop checks as (stamp, key/values)."""

    states: dict[str, dict[int, tuple[str, tuple[float, ...]]]] = field(default_factory=dict)
    loops: list[tuple[int, tuple[tuple[str, str], ...]]] = field(default_factory=list)
    duplicates: int = 0
    checks: list[tuple[int, tuple[tuple[str, str], ...]]] = field(default_factory=list)


def read_outputs(path: str | os.PathLike[str]) -> Outputs:
    """The estimator outputs stored in a bag."""
    out = Outputs(states={topic: {} for topic in _STAMPED_TOPICS})
    with open_bag(path) as reader:
        wanted = [t for t in _STAMPED_TOPICS + _STATUS_TOPICS if t in reader.topics]
        for msg in reader.messages(wanted):
            if msg.topic in _STATUS_TOPICS:
                stamp, _frame, statuses = decode_diagnostic_array(msg.data)
                target = out.loops if msg.topic == TOPIC_LOOP_PHASE else out.checks
                for status in statuses:
                    target.append((stamp, tuple(status[4])))
                continue
            stamp, frame, values = _DECODERS[msg.topic](msg.data)
            table = out.states[msg.topic]
            if stamp in table:
                out.duplicates += 1
            table[stamp] = (frame, tuple(values))
    out.loops.sort()
    out.checks.sort()
    return out


@dataclass
class Comparison:
    """Result of :func:`compare_outputs`; ``identical`` when every value matches bit for bit."""

    counts_live: dict[str, int]
    counts_replay: dict[str, int]
    mismatches: list[str]

    @property
    def identical(self) -> bool:
        return not self.mismatches

    def describe(self) -> str:
        if self.identical:
            n = self.counts_live.get(TOPIC_ATTITUDE, 0)
            loops = self.counts_live.get(TOPIC_LOOP_PHASE, 0)
            text = f'bit-for-bit identical: {n} states x 3 topics and {loops} loop(s)'
            residuals = self.counts_live.get(TOPIC_ATTITUDE_RESIDUAL, 0)
            if residuals:
                text += (f', {residuals} attitude residual(s) and '
                         f'{self.counts_live.get(TOPIC_LOOP_CHECK, 0)} loop check(s)')
            return text
        head = '; '.join(self.mismatches[:5])
        more = f' (+{len(self.mismatches) - 5} more)' if len(self.mismatches) > 5 else ''
        return f'DIFFERENT: {head}{more}'


def _same(a: Any, b: Any) -> bool:
    # Bit for bit: float == would call -0.0 == 0.0 equal, so compare their repr too.
    return a == b and repr(a) == repr(b)


def compare_outputs(live: Outputs, replay: Outputs, max_report: int = 20) -> Comparison:
    """Compare two sets of outputs; mismatches are described in words."""
    mismatches: list[str] = []
    counts_live = {t: len(live.states.get(t, {})) for t in _STAMPED_TOPICS}
    counts_replay = {t: len(replay.states.get(t, {})) for t in _STAMPED_TOPICS}
    counts_live[TOPIC_LOOP_PHASE] = len(live.loops)
    counts_replay[TOPIC_LOOP_PHASE] = len(replay.loops)
    counts_live[TOPIC_LOOP_CHECK] = len(live.checks)
    counts_replay[TOPIC_LOOP_CHECK] = len(replay.checks)
    for topic in _STAMPED_TOPICS:
        a, b = live.states.get(topic, {}), replay.states.get(topic, {})
        only_live = sorted(set(a) - set(b))
        only_replay = sorted(set(b) - set(a))
        if only_live:
            mismatches.append(f'{topic}: {len(only_live)} stamp(s) only live '
                              f'(first {only_live[0]} ns)')
        if only_replay:
            mismatches.append(f'{topic}: {len(only_replay)} stamp(s) only in the replay '
                              f'(first {only_replay[0]} ns)')
        for stamp in sorted(set(a) & set(b)):
            if not _same(a[stamp], b[stamp]):
                if len(mismatches) < max_report:
                    mismatches.append(f'{topic} at {stamp} ns: live {a[stamp]} != '
                                      f'replay {b[stamp]}')
                else:
                    break
    for topic, a_list, b_list in ((TOPIC_LOOP_PHASE, live.loops, replay.loops),
                                  (TOPIC_LOOP_CHECK, live.checks, replay.checks)):
        if len(a_list) != len(b_list):
            mismatches.append(f'{topic}: {len(a_list)} status(es) live, '
                              f'{len(b_list)} in the replay')
        for (sa, va), (sb, vb) in zip(a_list, b_list):
            if sa != sb or va != vb:
                diff = [k for (k, x), (_, y) in zip(va, vb) if x != y]
                mismatches.append(f'{topic} at {sa} ns: differs in {diff or "stamp/keys"}')
    if live.duplicates or replay.duplicates:
        mismatches.append(f'duplicate stamps: {live.duplicates} live, {replay.duplicates} replay')
    return Comparison(counts_live, counts_replay, mismatches)


def compare_bags(live_path: str | os.PathLike[str],
                 replay_path: str | os.PathLike[str]) -> Comparison:
    """Compare the estimator outputs of a live recording with those of its replay."""
    return compare_outputs(read_outputs(live_path), read_outputs(replay_path))
