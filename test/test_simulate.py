"""Simulated runs as a user gets them: default durations with loops in them, a streamed
``satphase simulate`` (memory flat in the duration), the scenario table in ``--help``, a
real example in ``config/telemetry_simulator.yaml``."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.parameters import SIMULATOR_PARAMETERS, defaults
from satphase.core.scenarios import (DEFAULT_SCENARIO, SCENARIO_NAMES, make_scenario,
                                     scenario_class, scenario_settings)
from satphase.core.types import KIND_LOOP
from satphase.io.yaml_text import load_yaml

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('name', SCENARIO_NAMES)
def test_default_durations_hold_two_full_loops(name):
    """The simulator node's default (``duration: 0``) and ``satphase simulate``'s (no
    ``--duration``): the scenario's own, with at least two closed loops in it."""
    scenario = make_scenario(name)
    node_default = defaults('node', table=SIMULATOR_PARAMETERS)['duration']
    duration = scenario.run_duration(node_default)
    assert duration == scenario.run_duration(None) == scenario_class(name).default_duration
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(
        scenario.estimator_parameters()))
    loops = []
    for sample in scenario.sample(duration, 20.0):
        result = estimator.feed(sample)
        assert result.accepted, result
        loops += [loop for loop in result.loops if loop.kind == KIND_LOOP]
    assert len(loops) >= 2, (name, duration, len(loops))


@pytest.mark.slow
def test_simulate_streams_its_output(tmp_path):
    """A run of 10 million samples has written its first 20,000 samples within seconds and
    a few tens of MB: nothing is made for the whole duration before writing (before, the
    samples, the truth and their Python objects for the whole run were)."""
    code = textwrap.dedent(f'''
        import resource, sys, time
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))   # a runaway fails fast
        from satphase.simulate import simulate_bag
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.monotonic()
        class Stop(Exception):
            pass
        def progress(p):
            if p.stage == 'write' and p.done >= 20000:
                raise Stop
        try:
            simulate_bag('antenna_axis3', {str(tmp_path / 'long.mcap')!r}, duration=1e6,
                         rate=10.0, progress=progress)
        except Stop:
            grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
            print(grown, time.monotonic() - t0)
    ''')
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-2000:]
    grown_kb, seconds = run.stdout.split()
    assert int(grown_kb) < 40_000, grown_kb       # KB, for a run that would hold 10^7 samples
    assert float(seconds) < 30.0, seconds
    assert not (tmp_path / 'long.mcap').exists()  # an interrupted run leaves no output


def test_simulate_help_lists_the_scenario_table():
    run = subprocess.run([sys.executable, '-m', 'satphase.cli', 'simulate', '--help'],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    text = ' '.join(run.stdout.split())
    for name in SCENARIO_NAMES:
        cls = scenario_class(name)
        assert f'{name} ({cls.default_duration:g} s by default): ' \
               f'{" ".join(cls.description.split())}' in text, name
        for setting, value in scenario_settings(name).items():
            assert f'{setting}={value}'.replace(', ', ',') in text, (name, setting)
    assert 'measured_attitude_rate=0.0' in text and 'anomaly_stop_time=-1.0' in text


def test_simulator_yaml_example_is_a_real_setting():
    """The example in the comment of scenario_overrides is quoted and a setting of the
    default scenario (it was '{spin_rate: 0.5}', a setting of none)."""
    text = (ROOT / 'config' / 'telemetry_simulator.yaml').read_text()
    line = next(line for line in text.splitlines() if 'scenario_overrides:' in line)
    example = re.search(r"e\.g\. '(\{.*\})'", line)
    assert example is not None, line
    settings = load_yaml(example.group(1), 'example')
    tree = yaml.safe_load(text)['telemetry_simulator']['ros__parameters']
    assert tree['scenario'] == DEFAULT_SCENARIO
    scenario = make_scenario(DEFAULT_SCENARIO, settings)
    assert all(scenario.settings[key] == value for key, value in settings.items())


def test_simulate_without_truth_replays(tmp_path):
    """``--no-truth`` (for long runs at scale: the truth's integration is most of the time)
    leaves out /satphase/truth/attitude only; the same telemetry bytes, and it replays."""
    from satphase.io.reader import open_bag
    from satphase.replay import replay_bag
    from satphase.simulate import simulate_bag

    with_truth, without = tmp_path / 'with.mcap', tmp_path / 'without.mcap'
    simulate_bag('rotor', with_truth, duration=5.0, rate=10.0)
    simulate_bag('rotor', without, duration=5.0, rate=10.0, truth=False)

    def messages(path):
        with open_bag(path) as reader:
            return [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]

    assert messages(without) == [m for m in messages(with_truth)
                                 if m[0] != '/satphase/truth/attitude']
    assert replay_bag(without, tmp_path / 'out.mcap').samples == 51


@pytest.mark.parametrize('name, rate', [pytest.param(name, 10.0, marks=pytest.mark.slow)
                                        if name == 'moving_mass' else (name, 10.0)
                                        for name in SCENARIO_NAMES]
                         + [('antenna_axis3', 0.7),
                            pytest.param('moving_mass', 100.0, marks=pytest.mark.slow)])
def test_truth_is_solve_ivp_with_t_eval_bit_for_bit(name, rate):
    """The streamed truth (scipy's DOP853 stepped by satphase.core.dop853, the model made for
    each step's stages, numpy's solver unwrapped, the dense outputs of many steps evaluated
    together)
    gives exactly the states of the straightforward solve_ivp(..., t_eval) over the whole
    run, in blocks of any size."""
    import numpy as np
    from scipy import integrate

    scenario = make_scenario(name)
    stamps = [s.stamp_ns for s in scenario.sample(40.0, rate)]
    times = np.array([(s - stamps[0]) * 1e-9 for s in stamps])

    def rhs(t, y):
        tt = np.array([t])
        inertia, lo = scenario.inertia(tt)[0], scenario.internal_momentum(tt)[0]
        pi = y[4:]
        omega = np.linalg.solve(inertia, pi - lo)
        x, yq, z, w = y[:4]
        ox, oy, oz = omega
        dq = 0.5 * np.array([w * ox + yq * oz - z * oy, w * oy + z * ox - x * oz,
                             w * oz + x * oy - yq * ox, -x * ox - yq * oy - z * oz])
        return np.concatenate([dq, np.cross(pi, omega)])

    q0 = np.array(scenario.settings['initial_attitude'], dtype=float)
    y0 = np.concatenate([q0 / np.linalg.norm(q0), scenario.initial_momentum()])
    sol = integrate.solve_ivp(rhs, (0.0, times[-1]), y0, method='DOP853', t_eval=times,
                              rtol=2.5e-14, atol=2.5e-14)
    inertia, lo = scenario.inertia(times), scenario.internal_momentum(times)
    expected = []
    for k, row in enumerate(sol.y.T):
        omega = np.linalg.solve(inertia[k], row[4:] - lo[k])
        expected.append(((row[:4] / np.linalg.norm(row[:4])).tolist(), row[4:].tolist(),
                         omega.tolist()))
    got = [(list(s.attitude), list(s.body_momentum), list(s.angular_velocity))
           for block in scenario.truth_blocks(iter(stamps), stamps[-1]) for s in block]
    assert got == expected
    small = [row for block in scenario.truth_arrays(iter(stamps), stamps[-1], batch=7)
             for row in block.states.tolist()]
    assert small == sol.y.T.tolist()


@pytest.mark.parametrize('name, duration, rate, overrides, truth', [
    ('antenna_axis3', 30.0, 10.0, {}, True),
    ('moving_mass', 20.0, 7.0, {'measured_attitude_rate': 3.0, 'measured_attitude_noise': 1e-3,
                                'anomaly_stop_time': 5.0}, True),
    ('rotor', 15.0, 10.0, {'measured_attitude_rate': 10.0}, False),
    ('rigid', 0.0, 10.0, {}, True),
])
def test_simulate_is_the_per_message_bag(tmp_path, name, duration, rate, overrides, truth):
    """The bulk simulate (arrays, bulk encoders, write_messages) writes the bytes of the
    per-message assembly: per sample, the measured attitudes up to its stamp, then its
    inertia, internal momentum and truth, each encoded and written alone."""
    from satphase.core.scenarios import SIMULATION_EPOCH_NS
    from satphase.io.messages import (TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM,
                                      TOPIC_MEASURED_ATTITUDE, TOPIC_TRUTH_ATTITUDE, TOPIC_TYPES,
                                      encode_inertia_stamped, encode_quaternion_stamped,
                                      encode_vector3_stamped)
    from satphase.io.metadata import PARAMETERS_METADATA_NAME, parameters_metadata
    from satphase.io.writer import BagWriter
    from satphase.simulate import (SCENARIO_METADATA_NAME, measured_settings, simulate_bag,
                                   simulated_measurements)

    bulk = tmp_path / 'bulk.mcap'
    simulate_bag(name, bulk, duration=duration, rate=rate, overrides=overrides, truth=truth)
    settings = dict(overrides)
    measured = measured_settings(settings)
    scenario = make_scenario(name, settings)
    duration = scenario.run_duration(duration)
    samples = scenario.sample(duration, rate)
    states = scenario.truth([s.stamp_ns for s in samples]) if truth else []
    measurements = simulated_measurements(scenario, SIMULATION_EPOCH_NS, duration, measured)
    reference = tmp_path / 'reference.mcap'
    with BagWriter(reference, flush_interval_s=None) as w:
        topics = [TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM] + [TOPIC_TRUTH_ATTITUDE] * truth \
            + [TOPIC_MEASURED_ATTITUDE] * bool(measurements)
        for topic in topics:
            w.add_topic(topic, TOPIC_TYPES[topic])
        params = dict(scenario.estimator_parameters(), scenario=name, rate=rate,
                      duration=duration)
        w.add_metadata(PARAMETERS_METADATA_NAME, parameters_metadata(params))
        w.add_metadata(SCENARIO_METADATA_NAME, {
            'name': name, **parameters_metadata(scenario.settings),
            **(parameters_metadata(measured) if measurements else {})})
        pending = list(measurements)
        for k, sample in enumerate(samples):
            while pending and pending[0][0] <= sample.stamp_ns:
                stamp, quaternion = pending.pop(0)
                w.write(TOPIC_MEASURED_ATTITUDE, stamp,
                        encode_quaternion_stamped(stamp, 'inertial', quaternion))
            w.write(TOPIC_INERTIA, sample.stamp_ns, encode_inertia_stamped(
                sample.stamp_ns, 'body', 1.0, (0.0, 0.0, 0.0), sample.inertia))
            w.write(TOPIC_INTERNAL_MOMENTUM, sample.stamp_ns, encode_vector3_stamped(
                sample.stamp_ns, 'body', sample.internal_momentum))
            if truth:
                w.write(TOPIC_TRUTH_ATTITUDE, sample.stamp_ns, encode_quaternion_stamped(
                    sample.stamp_ns, 'inertial', states[k].attitude))
        for stamp, quaternion in pending:
            w.write(TOPIC_MEASURED_ATTITUDE, stamp,
                    encode_quaternion_stamped(stamp, 'inertial', quaternion))
    assert bulk.read_bytes() == reference.read_bytes()


def test_simulate_reports_progress_per_batch(tmp_path):
    """Progress in stage 'write', once per 4,096 samples and at the end."""
    from satphase.simulate import simulate_bag

    seen = []
    simulate_bag('rotor', tmp_path / 'p.mcap', duration=1000.0, rate=10.0, truth=False,
                 progress=seen.append)
    assert [p.done for p in seen] == [0.0, 4096.0, 8192.0, 10001.0]
    assert {(p.stage, p.total, p.unit) for p in seen} == {('write', 10001, 'sample')}
