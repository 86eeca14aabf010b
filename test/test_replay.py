"""The offline replay (satphase.replay) with the real estimator and scenarios."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from satphase.core.config import EstimatorConfig, merge_parameters, validate_parameters
from satphase.core.estimator import AttitudeEstimator
from satphase.core.kernel import active_kernel
from satphase.core.report import loop_from_values
from satphase.core.scenarios import make_scenario
from satphase.errors import BagError, MissingTopicsError, ParameterError
from satphase.io import messages as M
from satphase.io.metadata import bag_parameters, parameters_metadata
from satphase.io.parameter_file import load_parameter_file, parse_override, resolve_parameters
from satphase.io.reader import open_bag
from satphase.io.writer import BagWriter
from satphase.replay import OUTPUT_TOPICS, replay_bag, replay_telemetry

SAMPLE = Path(__file__).resolve().parent.parent / 'bags' / 'antenna_axis3_60s.mcap'
T0 = 1_767_225_600 * 10**9


def simulate(path: Path, name: str, duration: float, rate: float, *,
             with_momentum: bool = True, overrides: dict | None = None,
             mutate=None) -> tuple[list, dict]:
    """A telemetry bag like `satphase simulate` writes; returns (samples, parameters)."""
    scenario = make_scenario(name, overrides)
    samples = scenario.sample(duration, rate, T0)
    params = scenario.estimator_parameters()
    with BagWriter(path) as w:
        w.add_topic(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED)
        if with_momentum:
            w.add_topic(M.TOPIC_INTERNAL_MOMENTUM, M.TYPE_VECTOR3_STAMPED)
        w.add_metadata('satphase.parameters', parameters_metadata(params))
        rows = []
        for s in samples:
            rows.append((M.TOPIC_INERTIA, s.stamp_ns, s.stamp_ns, 'body', s.inertia))
            if with_momentum:
                rows.append((M.TOPIC_INTERNAL_MOMENTUM, s.stamp_ns, s.stamp_ns, 'body',
                             s.internal_momentum))
        if mutate is not None:
            rows = mutate(rows)
        for topic, log_time, stamp, frame, values in rows:
            if topic == M.TOPIC_INERTIA:
                data = M.encode_inertia_stamped(stamp, frame, 1.0, (0, 0, 0), values)
            else:
                data = M.encode_vector3_stamped(stamp, frame, values)
            w.write(topic, log_time, data)
    return samples, params


def decoded(path: Path, topic: str) -> list[tuple]:
    out = []
    for m in open_bag(path).messages([topic]):
        if topic == M.TOPIC_ATTITUDE:
            out.append((m.log_time_ns,) + M.decode_quaternion_stamped(m.data))
        elif topic == M.TOPIC_LOOP_PHASE:
            out.append((m.log_time_ns,) + M.decode_diagnostic_array(m.data))
        else:
            out.append((m.log_time_ns,) + M.decode_vector3_stamped(m.data))
    return out


# --------------------------------------------------------------------------- the sample bag


@pytest.fixture(scope='module')
def sample_replay(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp('replay') / 'out.mcap'
    return out, replay_bag(SAMPLE, out, {})


def test_sample_bag_replay_outputs(sample_replay) -> None:
    out, result = sample_replay
    reader = open_bag(SAMPLE)
    n = reader.message_counts[M.TOPIC_INERTIA]
    assert result.samples == n and result.rejected == 0 and result.damage is None
    assert len(result.loops) >= 2
    out_reader = open_bag(out)
    assert set(out_reader.topics) == set(reader.topics) | set(OUTPUT_TOPICS)
    counts = out_reader.message_counts
    for topic in (M.TOPIC_ATTITUDE, M.TOPIC_BODY_MOMENTUM, M.TOPIC_ANGULAR_VELOCITY):
        assert counts[topic] == n
    assert counts[M.TOPIC_LOOP_PHASE] == len(result.loops)
    # Input topics copied byte for byte with their log times and sequence numbers.
    for topic in reader.topics:
        assert [(m.log_time_ns, m.publish_time_ns, m.sequence, m.data)
                for m in reader.messages([topic])] == \
            [(m.log_time_ns, m.publish_time_ns, m.sequence, m.data)
             for m in out_reader.messages([topic])]
        assert out_reader.channels[topic].schema_data == reader.channels[topic].schema_data
    stamps = [m.log_time_ns for m in reader.messages([M.TOPIC_INERTIA])]
    att = decoded(out, M.TOPIC_ATTITUDE)
    assert [a[0] for a in att] == stamps and [a[1] for a in att] == stamps
    assert {a[2] for a in att} == {'inertial'}
    assert all(abs(math.hypot(*a[3]) - 1.0) < 1e-12 for a in att)
    omega = decoded(out, M.TOPIC_ANGULAR_VELOCITY)
    assert {o[2] for o in omega} == {'body'} and [o[1] for o in omega] == stamps
    params = bag_parameters(out_reader)
    assert params['initial_angular_velocity'] == [0.2, 0.0, 0.4]
    assert params['interpolation_order'] == EstimatorConfig().interpolation_order


def test_sample_bag_attitude_matches_truth(sample_replay) -> None:
    out, _ = sample_replay
    truth = {m.log_time_ns: M.decode_quaternion_stamped(m.data)[2]
             for m in open_bag(SAMPLE).messages([M.TOPIC_TRUTH_ATTITUDE])}
    worst = 0.0
    for _, stamp, _, q in decoded(out, M.TOPIC_ATTITUDE):
        t = truth[stamp]
        dot = abs(sum(a * b for a, b in zip(q, t)))
        worst = max(worst, 2 * math.acos(min(1.0, dot)))
    assert worst < 1e-6


def test_loop_phase_messages(sample_replay) -> None:
    out, result = sample_replay
    loops = decoded(out, M.TOPIC_LOOP_PHASE)
    assert len(loops) == len(result.loops)
    for (log_time, stamp, _frame, statuses), loop in zip(loops, result.loops):
        assert log_time == stamp == loop.end_ns
        assert len(statuses) == 1
        level, name, _message, _hw, values = statuses[0]
        assert name == 'satphase/loop_phase'
        fields = loop_from_values(dict(values))
        assert fields['theta_m'] == loop.theta_m
        assert fields['theta_integrated'] == loop.theta_integrated
        assert abs(loop.formula_residual) < 1e-9


def test_replay_equals_direct_estimator_run(sample_replay) -> None:
    """The bag replay is bit-identical to feeding the estimator directly."""
    out, result = sample_replay
    params = bag_parameters(open_bag(SAMPLE))
    scenario = make_scenario(params['scenario'])
    samples = scenario.sample(params['duration'], params['rate'], T0)
    config = EstimatorConfig.from_parameters(scenario.estimator_parameters())
    states, loops = AttitudeEstimator(config).run(samples)
    assert [(s.stamp_ns, s.attitude) for s in states] == \
        [(a[1], a[3]) for a in decoded(out, M.TOPIC_ATTITUDE)]
    assert [(s.stamp_ns, s.body_momentum) for s in states] == \
        [(b[1], b[3]) for b in decoded(out, M.TOPIC_BODY_MOMENTUM)]
    assert [lp.to_dict() for lp in loops] == [lp.to_dict() for lp in result.loops]


def test_pure_function_matches_bag_replay(sample_replay) -> None:
    out, result = sample_replay
    reader = open_bag(SAMPLE)
    halves = []
    for m in reader.messages([M.TOPIC_INERTIA, M.TOPIC_INTERNAL_MOMENTUM]):
        if m.topic == M.TOPIC_INERTIA:
            stamp, frame, _, _, values = M.decode_inertia_stamped(m.data)
        else:
            stamp, frame, values = M.decode_vector3_stamped(m.data)
        halves.append((m.topic, stamp, frame, values))
    outcome = replay_telemetry(halves, bag_parameters(reader))
    assert outcome.samples == result.samples and outcome.rejections == {}
    assert [lp.to_dict() for lp in outcome.loops] == [lp.to_dict() for lp in result.loops]
    assert [s.attitude for s, _ in outcome.states] == \
        [a[3] for a in decoded(out, M.TOPIC_ATTITUDE)]


@pytest.mark.slow
def test_independent_readers_open_replay_output(sample_replay) -> None:
    from test_io_bag import check_ros2_profile, read_mcap_ros2, read_rosbags

    out, result = sample_replay
    check_ros2_profile(out)
    for msgs in (read_rosbags(out), read_mcap_ros2(out)):
        attitude = [m for m in msgs if m[0] == M.TOPIC_ATTITUDE]
        assert len(attitude) == result.samples
        q = attitude[-1][2]
        assert q.header.frame_id == 'inertial'
        assert abs(q.quaternion.x ** 2 + q.quaternion.y ** 2 + q.quaternion.z ** 2
                   + q.quaternion.w ** 2 - 1) < 1e-12
        loops = [m for m in msgs if m[0] == M.TOPIC_LOOP_PHASE]
        assert len(loops) == len(result.loops)
        assert loops[0][2].status[0].name == 'satphase/loop_phase'
        times = [m[1] for m in msgs]
        assert times == sorted(times)


def test_replaying_a_replayed_bag_replaces_outputs(sample_replay, tmp_path: Path) -> None:
    out, result = sample_replay
    again = tmp_path / 'again.mcap'
    second = replay_bag(out, again, {})
    assert sorted(second.replaced_topics) == sorted(OUTPUT_TOPICS)
    counts = open_bag(again).message_counts
    assert counts[M.TOPIC_ATTITUDE] == result.samples
    assert [lp.to_dict() for lp in second.loops] == [lp.to_dict() for lp in result.loops]


# --------------------------------------------------------------------------- variants


def test_bag_without_internal_momentum_means_zero(tmp_path: Path) -> None:
    bag = tmp_path / 'rigid.mcap'
    samples, params = simulate(bag, 'rigid', 20.0, 10.0, with_momentum=False)
    result = replay_bag(bag, tmp_path / 'out.mcap', {})
    assert result.samples == len(samples) and result.rejected == 0
    states, _ = AttitudeEstimator(EstimatorConfig.from_parameters(params)).run(samples)
    got = decoded(tmp_path / 'out.mcap', M.TOPIC_ATTITUDE)
    assert [g[3] for g in got] == [s.attitude for s in states]


def test_nonzero_internal_momentum(tmp_path: Path) -> None:
    bag = tmp_path / 'rotor.mcap'
    samples, params = simulate(bag, 'rotor', 20.0, 10.0)
    assert any(any(s.internal_momentum) for s in samples)
    result = replay_bag(bag, tmp_path / 'out.mcap', {})
    states, _ = AttitudeEstimator(EstimatorConfig.from_parameters(params)).run(samples)
    assert result.samples == len(samples)
    assert [g[3] for g in decoded(tmp_path / 'out.mcap', M.TOPIC_ANGULAR_VELOCITY)] == \
        [s.angular_velocity for s in states]
    # use_internal_momentum: false ignores L_o, as the node does.
    result0 = replay_bag(bag, tmp_path / 'out0.mcap', {'use_internal_momentum': False})
    assert result0.samples == len(samples)
    assert decoded(tmp_path / 'out0.mcap', M.TOPIC_ANGULAR_VELOCITY)[-1][3] != \
        states[-1].angular_velocity


def test_rejections_are_counted(tmp_path: Path) -> None:
    bag = tmp_path / 'bad.mcap'

    def mutate(rows):
        rows = list(rows)
        # sample 10: inertia not positive definite; sample 20: frames differ;
        # sample 30: momentum half missing; sample 40 duplicated (second one out of order).
        rows[20] = rows[20][:4] + ((-1.0, 0, 0, 1.0, 0, 1.0),)
        rows[41] = rows[41][:3] + ('other',) + rows[41][4:]
        del rows[61]
        dup = [r for r in rows if r[2] == rows[0][2] + 40 * 100_000_000]
        at = rows.index(dup[-1]) + 1
        rows[at:at] = [(r[0], r[1] + 1, r[2], r[3], r[4]) for r in dup]
        return rows

    samples, _ = simulate(bag, 'antenna_axis3', 10.0, 10.0, mutate=mutate)
    result = replay_bag(bag, tmp_path / 'out.mcap', {})
    assert result.rejections == {'not_positive_definite': 1, 'frame_mismatch': 1,
                                 'unpaired': 1, 'out_of_order': 1}
    assert result.samples == len(samples) - 3
    assert result.summary()['rejected'] == 4
    assert result.summary()['kernel'] == active_kernel()
    python = replay_bag(bag, tmp_path / 'python.mcap', {'kernel': 'python'})
    assert python.summary()['kernel'] == 'python'
    assert python.summary()['loops'] == result.summary()['loops']
    reset = replay_bag(bag, tmp_path / 'reset.mcap', {'reset_on_time_jump': True})
    assert reset.resets == 1 and 'out_of_order' not in reset.rejections


def test_malformed_telemetry_counted(tmp_path: Path) -> None:
    bag = tmp_path / 'garbled.mcap'
    _, params = simulate(bag, 'rigid', 2.0, 10.0, with_momentum=False)
    with BagWriter(tmp_path / 'g2.mcap') as w:
        w.add_topic(M.TOPIC_INERTIA, M.TYPE_INERTIA_STAMPED)
        w.add_metadata('satphase.parameters', parameters_metadata(params))
        for m in open_bag(bag).messages():
            w.write(m.topic, m.log_time_ns, m.data)
        w.write(M.TOPIC_INERTIA, T0 + 10**10, b'\x00\x01\x00\x00garbage')
    result = replay_bag(tmp_path / 'g2.mcap', tmp_path / 'out.mcap', {})
    assert result.rejections == {'malformed': 1} and result.samples == 21


def test_damaged_input_replays_readable_prefix(tmp_path: Path) -> None:
    bag = tmp_path / 'long.mcap'
    samples, _ = simulate(bag, 'antenna_axis3', 30.0, 20.0)
    # Rewrite with small chunks so a truncation keeps most of it.
    small = tmp_path / 'small.mcap'
    reader = open_bag(bag)
    with BagWriter(small, chunk_size=4096) as w:
        for topic, info in reader.channels.items():
            w.add_topic(topic, info.type_name)
        for name, data in reader.metadata.items():
            w.add_metadata(name, data)
        for m in reader.messages():
            w.write(m.topic, m.log_time_ns, m.data)
    data = small.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) * 2 // 3])
    result = replay_bag(cut, tmp_path / 'out.mcap', {})
    assert result.damage and 'truncated' in result.damage
    assert 0.5 * len(samples) < result.samples < len(samples)
    assert result.summary()['damage'] == result.damage
    assert open_bag(tmp_path / 'out.mcap').damage is None


def test_missing_topics(tmp_path: Path) -> None:
    bag = tmp_path / 'other.mcap'
    with BagWriter(bag) as w:
        w.add_topic('/chatter', M.TYPE_VECTOR3_STAMPED)
        w.add_topic('/imu/attitude', M.TYPE_QUATERNION_STAMPED)
        w.write('/chatter', 1, M.encode_vector3_stamped(1, 'a', (0, 0, 0)))
    with pytest.raises(MissingTopicsError) as info:
        replay_bag(bag, tmp_path / 'out.mcap', {})
    assert '/chatter' in str(info.value) and '/imu/attitude' in str(info.value)
    assert '/satphase/inertia' in str(info.value)
    assert not (tmp_path / 'out.mcap').exists()


def test_output_guards(tmp_path: Path) -> None:
    out = tmp_path / 'out.mcap'
    out.write_bytes(b'precious')
    with pytest.raises(BagError, match='exists'):
        replay_bag(SAMPLE, out, {})
    assert out.read_bytes() == b'precious'
    with pytest.raises(BagError, match='input'):
        replay_bag(SAMPLE, SAMPLE, {}, overwrite=True)
    with pytest.raises(ParameterError, match='bogus'):
        replay_bag(SAMPLE, tmp_path / 'new.mcap', {'bogus': 1})
    assert not (tmp_path / 'new.mcap').exists()


# --------------------------------------------------------------------------- parameters


def test_parse_override() -> None:
    assert parse_override('initial_attitude:=[0,0,0,1]') == ('initial_attitude', [0, 0, 0, 1])
    assert parse_override('integration_tolerance:=1.0e-10') == ('integration_tolerance', 1e-10)
    assert parse_override('integrator:=dopri5') == ('integrator', 'dopri5')
    assert parse_override('inertial_frame_id:=') == ('inertial_frame_id', '')
    with pytest.raises(ParameterError, match='name:=value'):
        parse_override('integrator=dopri5')


@pytest.mark.parametrize('key', ['/**', 'attitude_predictor', '/attitude_predictor',
                                 '/ns/attitude_predictor', 'nested'])
def test_parameter_file_sections(tmp_path: Path, key: str) -> None:
    body = 'ros__parameters:\n      integrator: dopri5\n      qos_depth: 10\n'
    if key == 'nested':
        text = f'ns:\n  attitude_predictor:\n    {body}'
    else:
        text = f'{key}:\n    {body}'
    text += 'telemetry_simulator:\n  ros__parameters:\n    integrator: nope\n'
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    namespace = '/ns' if key in ('/ns/attitude_predictor', 'nested') else '/'
    assert load_parameter_file(path, namespace=namespace) == {'integrator': 'dopri5',
                                                              'qos_depth': 10}


def test_parameter_file_precedence_and_errors(tmp_path: Path) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    integrator: dopri5\n    max_substeps: 5\n'
                    'attitude_predictor:\n  ros__parameters:\n    max_substeps: 7\n'
                    '    angular_momentum: [0.0, 0.0, 1.0]\n')
    bag = {'initial_angular_velocity': [0.1, 0.0, 0.3], 'integrator': 'dop853',
           'max_substeps': 1}
    merged = resolve_parameters(bag, path, ['max_substeps:=9'])
    assert merged['integrator'] == 'dopri5' and merged['max_substeps'] == 9
    assert merged['angular_momentum'] == [0.0, 0.0, 1.0]
    assert merged['initial_angular_velocity'] == []   # exclusive pair: the later one wins
    config = validate_parameters(merged)
    assert config.angular_momentum == (0.0, 0.0, 1.0) and config.max_substeps == 9
    bad = tmp_path / 'bad.yaml'
    bad.write_text('some_node:\n  ros__parameters:\n    a: 1\n')
    with pytest.raises(ParameterError, match='attitude_predictor'):
        load_parameter_file(bad)
    bad.write_text('[unclosed')
    with pytest.raises(ParameterError, match='YAML'):
        load_parameter_file(bad)
    with pytest.raises(ParameterError, match='parameter file .*none.yaml: no such file'):
        load_parameter_file(tmp_path / 'none.yaml')


def test_validate_parameters_names_the_culprit() -> None:
    base = {'initial_angular_velocity': [0.0, 0.0, 1.0]}
    with pytest.raises(ParameterError) as info:
        validate_parameters({**base, 'integratr': 'dop853'})
    assert info.value.name == 'integratr'
    with pytest.raises(ParameterError) as info:
        validate_parameters({**base, 'integration_tolerance': 'small'})
    assert info.value.name == 'integration_tolerance'
    with pytest.raises(ParameterError) as info:
        validate_parameters({**base, 'inertial_frame_id': 3})
    assert info.value.name == 'inertial_frame_id'
    # node-only and simulator names are tolerated
    validate_parameters({**base, 'qos_depth': 5, 'record_path': '', 'scenario': 'rigid',
                         'pairing_timeout': 1.0, 'use_sim_time': False})


def test_merge_parameters() -> None:
    assert merge_parameters(None, {'a': 1}, {}, {'a': 2, 'b': 3}) == {'a': 2, 'b': 3}
    assert merge_parameters({'angular_momentum': [1, 2, 3]},
                            {'initial_angular_velocity': [0, 0, 1]}) == \
        {'angular_momentum': [], 'initial_angular_velocity': [0, 0, 1]}


def test_lookahead_outputs_in_log_time_order(tmp_path: Path) -> None:
    """With a look-ahead the outputs lag the inputs; every reader still sees log-time order."""
    from test_io_bag import read_mcap_ros2

    out = tmp_path / 'la.mcap'
    result = replay_bag(SAMPLE, out, {'interpolation_lookahead': 2})
    assert result.samples == open_bag(SAMPLE).message_counts[M.TOPIC_INERTIA]
    counts = open_bag(out).message_counts
    assert counts[M.TOPIC_ATTITUDE] == result.samples   # finish() released the held outputs
    times = [m.log_time_ns for m in open_bag(out).messages()]
    assert times == sorted(times)
    times = [m[1] for m in read_mcap_ros2(out)]
    assert times == sorted(times)
