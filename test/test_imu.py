"""Issue 22 end to end: the five noise parameters, the covariance the pipeline attaches to
every state, and ``/satphase/imu`` (sensor_msgs/Imu) in a replay's output.

* The parameters: validated by the one table (finite, >= 0), one-line errors naming them.
* Noise 0: no propagation (no covariance source, no substeps kept for it) and no Imu
  message; with noise, every other output is the same message for message, byte for byte,
  and the chunked replay equals the per-message one (Imu messages included).
* The Imu messages read back by independent decoders (mcap_ros2 from the file's own schema;
  rosbags' Jazzy typestore from the CDR bytes): orientation and angular velocity are those
  of /satphase/attitude and /satphase/angular_velocity, the covariances those of the
  reference propagator run on the estimator directly, and no linear acceleration.
* The covariances against an integration of our own (no satphase arithmetic): scipy's
  DOP853 of R' = R hat(omega), Pi' = Pi x omega over the stencils' Lagrange interpolant
  (scipy's BarycentricInterpolator) of the samples' (I^-1, I^-1 L_o): central differences
  for the initial-state sigmas, a Monte Carlo of noisy telemetry for the telemetry noise.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.typesys import Stores, get_typestore
from scipy.integrate import solve_ivp
from scipy.interpolate import BarycentricInterpolator
from scipy.spatial.transform import Rotation

from satphase.core.config import EstimatorConfig
from satphase.core.estimator import AttitudeEstimator
from satphase.core.parameters import UNCERTAINTY_NAMES, predictor_spec
from satphase.core.pipeline import TelemetryPipeline
from satphase.core.scenarios import make_scenario
from satphase.core.types import TelemetrySample
from satphase.core.uncertainty import UncertaintyPropagator
from satphase.errors import ParameterError
from satphase.io.messages import (TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE, TOPIC_IMU, TOPIC_INERTIA,
                                  TOPIC_INTERNAL_MOMENTUM, TOPIC_LOOP_PHASE,
                                  decode_diagnostic_array, decode_imu, decode_loop_phase,
                                  encode_imu, encode_imus)
from satphase.replay import replay_bag
from satphase.simulate import simulate_bag

SCENARIO = 'moving_mass'     # crew motion: I(t) and L_o(t) both change (a gyrostat)
RATE = 10.0
DURATION = 30.0
INERTIA_NOISE = 1e-6         # kg m^2 per entry (inertia ~1 to 2.6 kg m^2)
INTERNAL_NOISE = 1e-6        # kg m^2/s per component (L_o ~ 0.03 kg m^2/s)
NOISE = {'inertia_noise': INERTIA_NOISE, 'internal_momentum_noise': INTERNAL_NOISE}
ATTITUDE_SIGMA = 1e-5        # rad per axis
RATE_SIGMA = 1e-6            # rad/s per axis
ORDER = 8                    # the default interpolation_order, the stencil of our integration


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """(log time, CDR bytes) of every message, by topic, in file order (mcap's reader)."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, 'rb') as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('imu') / 'telemetry.mcap'
    simulate_bag(SCENARIO, path, duration=DURATION, rate=RATE, truth=False)
    return path


@pytest.fixture(scope='module')
def replays(bag: Path) -> dict[str, Path]:
    """The bag replayed without noise, with the telemetry noise, with the initial-state
    sigmas, and with the telemetry noise message by message (bulk=False)."""
    out = {}
    for name, params, bulk in (('plain', {}, True), ('noise', NOISE, True),
                               ('initial', {'initial_attitude_sigma': ATTITUDE_SIGMA,
                                            'initial_angular_velocity_sigma': RATE_SIGMA}, True),
                               ('noise_per_message', NOISE, False)):
        out[name] = bag.parent / f'{name}.mcap'
        replay_bag(bag, out[name], params, bulk=bulk)
    return out


# ------------------------------------------------------------------ parameters
@pytest.mark.parametrize('name', UNCERTAINTY_NAMES)
@pytest.mark.parametrize('value', [-1e-9, math.nan, math.inf, -math.inf, 'a', True, [1e-6]])
def test_noise_parameters_refuse_what_is_not_a_finite_level(name: str, value: Any) -> None:
    with pytest.raises(ParameterError) as err:
        TelemetryPipeline({name: value})
    text = str(err.value)
    assert name in text and '\n' not in text, text


@pytest.mark.parametrize('name', UNCERTAINTY_NAMES)
def test_noise_parameters_default_to_zero_and_take_levels(name: str) -> None:
    spec = predictor_spec(name)
    assert spec.default == 0.0 and spec.layer == 'estimator' and spec.low == 0.0
    assert TelemetryPipeline().uncertainty is None
    assert TelemetryPipeline({name: 0}).uncertainty is None
    pipe = TelemetryPipeline({name: 1e-7})
    assert getattr(pipe.config, name) == 1e-7 and pipe.config.uncertainty
    assert isinstance(pipe.uncertainty, UncertaintyPropagator)


# ------------------------------------------------------------------ noise 0, noise on
def test_no_noise_no_propagation_no_imu(bag: Path, replays: dict[str, Path]) -> None:
    """Without a noise level the estimator keeps no substeps (its compiled path without the
    dense output, as before issue 22: use_measured_attitude off here) and nothing is
    propagated; the Imu channel is there, empty."""
    pipe = TelemetryPipeline({'use_measured_attitude': False})
    assert pipe.uncertainty is None and not pipe._need_substeps
    assert TelemetryPipeline({'use_measured_attitude': False, **NOISE})._need_substeps
    messages = _messages(replays['plain'])
    assert TOPIC_IMU not in messages
    from mcap.reader import make_reader
    with open(replays['plain'], 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert TOPIC_IMU in {channel.topic for channel in summary.channels.values()}


def test_noise_changes_no_other_output(replays: dict[str, Path]) -> None:
    """With noise: the same messages, times and bytes on every other topic, but for the
    loops' new key theta_m_sigma on /satphase/loop_phase."""
    plain, noisy = _messages(replays['plain']), _messages(replays['noise'])
    imu = noisy.pop(TOPIC_IMU)
    loops, plain_loops = noisy.pop(TOPIC_LOOP_PHASE), plain.pop(TOPIC_LOOP_PHASE)
    assert noisy == plain
    assert len(loops) == len(plain_loops) >= 1
    for (time, data), (plain_time, plain_data) in zip(loops, plain_loops):
        (level, name, message, hardware, values), = decode_diagnostic_array(data)[2]
        assert values[-1][0] == 'theta_m_sigma' and float(values[-1][1]) > 0.0
        assert (time, [(level, name, message, hardware, values[:-1])]) == \
            (plain_time, decode_diagnostic_array(plain_data)[2])
    assert len(imu) == len(plain[TOPIC_ATTITUDE])   # one per state
    # and in the file's order: each state's Imu right after its three state messages
    assert _messages(replays['noise_per_message']) == _messages(replays['noise'])


def test_imu_encoders_agree() -> None:
    rng = np.random.default_rng(3)
    q, w = rng.standard_normal((5, 4)), rng.standard_normal((5, 3))
    c = rng.standard_normal((5, 18))
    stamps = [10 ** 18 + k for k in range(5)]
    packed = encode_imus(stamps, 'body', q, w, c)
    for k in range(5):
        one = encode_imu(stamps[k], 'body', q[k], c[k, :9], w[k], c[k, 9:])
        assert packed[k] == one
        message = decode_imu(one)
        assert message.orientation == tuple(q[k]) and message.angular_velocity == tuple(w[k])
        assert message.orientation_covariance == tuple(c[k, :9])
        assert message.angular_velocity_covariance == tuple(c[k, 9:])


# ------------------------------------------------------------------ read back independently
def _stamp(message: Any) -> int:
    """header.stamp of a decoded message, integer ns."""
    return int(message.header.stamp.sec) * 10 ** 9 + int(message.header.stamp.nanosec)


def _read_imu(path: Path) -> list[Any]:
    """The Imu messages as mcap_ros2 decodes them, from the schema stored in the file."""
    return [m.ros_msg for m in read_ros2_messages(str(path), topics=[TOPIC_IMU])]


def _states_direct(samples: list[TelemetrySample], params: dict[str, Any],
                   propagator: UncertaintyPropagator
                   ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """(Cov(d), Cov(omega_B)) by state stamp: the estimator fed sample by sample, the
    reference propagator run over its substeps (test_uncertainty's way)."""
    estimator = AttitudeEstimator(EstimatorConfig.from_parameters(params))
    out = {}
    results = [estimator.feed(sample, need_substeps=True) for sample in samples]
    results.append(estimator.finish())
    for result in results:
        for state in propagator.add(result.substeps):
            out[state.stamp_ns] = (np.array(state.covariance).reshape(6, 6)[:3, :3],
                                   np.array(state.angular_velocity).reshape(3, 3))
    return out


def _telemetry(path: Path) -> list[TelemetrySample]:
    """The bag's samples, decoded by mcap_ros2."""
    inertia, internal = {}, {}
    for m in read_ros2_messages(str(path), topics=[TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM]):
        msg = m.ros_msg
        stamp = _stamp(msg)
        if m.channel.topic == TOPIC_INERTIA:
            i = msg.inertia
            inertia[stamp] = (i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz)
        else:
            internal[stamp] = (msg.vector.x, msg.vector.y, msg.vector.z)
    assert inertia.keys() == internal.keys()
    return [TelemetrySample(stamp, inertia[stamp], internal[stamp])  # type: ignore[arg-type]
            for stamp in sorted(inertia)]


def test_imu_read_back_matches_the_states_and_the_propagator(bag: Path,
                                                             replays: dict[str, Path]) -> None:
    imu = _read_imu(replays['noise'])
    attitude = {_stamp(m.ros_msg): m.ros_msg.quaternion for m in
                read_ros2_messages(str(replays['noise']), topics=[TOPIC_ATTITUDE])}
    omega = {_stamp(m.ros_msg): m.ros_msg for m in
             read_ros2_messages(str(replays['noise']), topics=[TOPIC_ANGULAR_VELOCITY])}
    samples = _telemetry(bag)
    params = make_scenario(SCENARIO).estimator_parameters()
    direct = _states_direct(samples, params, UncertaintyPropagator(
        INERTIA_NOISE, INTERNAL_NOISE, interpolation_order=ORDER))
    assert len(imu) == len(samples) == len(direct)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    raw = [data for _, data in _messages(replays['noise'])[TOPIC_IMU]]
    for message, data in zip(imu, raw):
        stamp = _stamp(message)
        assert message.header.frame_id == 'body'
        q, w = attitude[stamp], omega[stamp]
        # the very quaternion and rate of the state topics (x, y, z, w in the same order)
        assert (message.orientation.x, message.orientation.y, message.orientation.z,
                message.orientation.w) == (q.x, q.y, q.z, q.w)
        assert (message.angular_velocity.x, message.angular_velocity.y,
                message.angular_velocity.z) == (w.vector.x, w.vector.y, w.vector.z)
        assert w.header.frame_id == message.header.frame_id
        # the propagator's own numbers, row-major, to the bit (the same arithmetic on the
        # same substeps: the replay's block of DenseLog rows, here feed() one by one)
        cov_d, cov_w = direct[stamp]
        assert list(message.orientation_covariance) == cov_d.ravel().tolist()
        assert list(message.angular_velocity_covariance) == cov_w.ravel().tolist()
        assert (cov_d == cov_d.T).all()
        if stamp != samples[0].stamp_ns:
            assert np.linalg.eigvalsh(cov_d).min() > 0.0
        else:   # the initial attitude stated exact (initial_attitude_sigma 0)
            assert (cov_d == 0.0).all()
        assert list(message.linear_acceleration_covariance) == [-1.0] + [0.0] * 8
        assert (message.linear_acceleration.x, message.linear_acceleration.y,
                message.linear_acceleration.z) == (0.0, 0.0, 0.0)
        # rosbags' Jazzy definition of the type reads the same bytes the same way
        other = typestore.deserialize_cdr(data, 'sensor_msgs/msg/Imu')
        assert other.orientation_covariance.tolist() == list(message.orientation_covariance)
        assert other.angular_velocity_covariance.tolist() == \
            list(message.angular_velocity_covariance)
        assert other.linear_acceleration_covariance[0] == -1.0


# ------------------------------------------------------------------ our own integration
def _interval_models(stamps: np.ndarray, rows: np.ndarray) -> list[tuple[float, float, Any]]:
    """Per telemetry interval (t_a, t_b, the Lagrange interpolant of its stencil, scipy's):
    the newest ORDER samples up to the interval's end (the first ORDER while fewer have
    come), as docs/physics.md states the estimator's causal stencils. ``rows``: (N, K) per
    sample, the (J six entries, v) of every case side by side."""
    t = (stamps - stamps[0]) * 1e-9
    out = []
    for end in range(1, len(t)):
        last = max(end, ORDER - 1)
        nodes = slice(last - ORDER + 1, last + 1)
        out.append((t[end - 1], t[end], BarycentricInterpolator(t[nodes], rows[nodes])))
    return out


def _fields(inertia: np.ndarray, internal: np.ndarray) -> np.ndarray:
    """(J six entries, v = J L_o) of samples (..., 6) and (..., 3), numpy's inverse."""
    full = inertia[..., [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(*inertia.shape[:-1], 3, 3)
    j = np.linalg.inv(full)
    v = np.einsum('...ij,...j->...i', j, internal)
    return np.concatenate([j.reshape(*j.shape[:-2], 9)[..., [0, 1, 2, 4, 5, 8]], v], axis=-1)


def _integrate(models: list[tuple[float, float, Any]], r0: np.ndarray, pi0: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """DOP853 of (R, Pi) of C cases at once (r0 (C, 3, 3), pi0 (C, 3)) over the intervals;
    (R (N, C, 3, 3), Pi (N, C, 3)) at every sample. One solve_ivp per interval for all cases
    (the same steps for all: central differences see no step-size noise)."""
    cases = r0.shape[0]
    y = np.concatenate([r0.reshape(cases, 9), pi0], axis=1).ravel()
    states = [y.copy()]

    def rhs(t: float, y: np.ndarray, model: Any) -> np.ndarray:
        s = y.reshape(cases, 12)
        r, pi = s[:, :9].reshape(cases, 3, 3), s[:, 9:]
        f = model(t).reshape(cases, 9)
        j = f[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(cases, 3, 3)
        w = np.einsum('cij,cj->ci', j, pi) - f[:, 6:]
        hat = np.zeros((cases, 3, 3))
        hat[:, 0, 1], hat[:, 0, 2], hat[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        hat[:, 1, 0], hat[:, 2, 0], hat[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
        return np.concatenate([(r @ hat).reshape(cases, 9), np.cross(pi, w)], axis=1).ravel()

    for t_a, t_b, model in models:
        sol = solve_ivp(rhs, (t_a, t_b), y, method='DOP853', rtol=1e-13, atol=1e-15,
                        args=(model,))
        assert sol.success
        y = sol.y[:, -1]
        states.append(y.copy())
    out = np.array(states).reshape(len(states), cases, 12)
    return out[:, :, :9].reshape(len(states), cases, 3, 3), out[:, :, 9:]


def _omega(fields: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """omega_B = J_n Pi - v_n at each sample n (fields (N, C, 9), pi (N, C, 3))."""
    j = fields[..., [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(*fields.shape[:-1], 3, 3)
    return np.einsum('...ij,...j->...i', j, pi) - fields[..., 6:]


def _rotvec(r_pred: np.ndarray, r_true: np.ndarray) -> np.ndarray:
    """d of R_true = R_pred exp(hat d), scipy's logarithm (..., 3)."""
    shape = r_pred.shape[:-2]
    rel = np.einsum('...ji,...jk->...ik', r_pred, r_true).reshape(-1, 3, 3)
    return Rotation.from_matrix(rel).as_rotvec().reshape(*shape, 3)


def _imu_covariances(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, Cov(d) (N, 3, 3), Cov(omega_B) (N, 3, 3)) of a replay's Imu messages."""
    imu = _read_imu(path)
    return (np.array([_stamp(m) for m in imu]),
            np.array([m.orientation_covariance for m in imu]).reshape(-1, 3, 3),
            np.array([m.angular_velocity_covariance for m in imu]).reshape(-1, 3, 3))


def _start(params: dict[str, Any], samples: list[TelemetrySample]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    stamps = np.array([s.stamp_ns for s in samples])
    inertia = np.array([s.inertia for s in samples])
    internal = np.array([s.internal_momentum for s in samples])
    r0 = Rotation.from_quat(params['initial_attitude']).as_matrix()   # scipy: (x, y, z, w)
    return stamps, inertia, internal, r0


#: Times (s) the covariances are compared at: the warm-up, a few stencils on, the end.
TIMES = (0.5, 2.0, 5.0, 10.0, 20.0, 30.0)


def test_our_integration_agrees_with_the_estimator(bag: Path, replays: dict[str, Path]
                                                   ) -> None:
    """The integration the checks below use is the estimator's model: its noiseless
    attitude is the replay's within 1e-11 rad over the 300 intervals (both bound the local
    error per step near 1e-12 rad and below; measured: 9e-15 rad), four orders below the
    errors the noise causes (1e-7 rad and more)."""
    params = make_scenario(SCENARIO).estimator_parameters()
    stamps, inertia, internal, r0 = _start(params, _telemetry(bag))
    fields = _fields(inertia, internal)
    full0 = inertia[0, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
    pi0 = full0 @ np.array(params['initial_angular_velocity']) + internal[0]
    r, _pi = _integrate(_interval_models(stamps, fields), r0[None], pi0[None])
    attitude = [m.ros_msg.quaternion for m in
                read_ros2_messages(str(replays['plain']), topics=[TOPIC_ATTITUDE])]
    predicted = Rotation.from_quat([[q.x, q.y, q.z, q.w] for q in attitude]).as_matrix()
    error = np.linalg.norm(_rotvec(predicted, r[:, 0]), axis=1)
    print('largest attitude difference to the estimator:', error.max())
    assert error.max() < 1e-11


def test_initial_state_covariance_against_central_differences(
        bag: Path, replays: dict[str, Path]) -> None:
    """Cov(d) and Cov(omega_B) of the initial-state sigmas alone: sigma_a^2 S_a S_a^T +
    sigma_w^2 S_w S_w^T, S the central differences of our integration in the body-frame
    initial attitude (R0 exp(eps e_i)) and in the initial body rate. Tolerance 1e-6 of the
    largest entry: the central difference's truncation (eps^2 times the third derivative:
    ~1e-10 relative at eps 1e-6 rad, 1e-5 rad/s), DOP853's error (rtol 1e-13, the same
    steps for every case, so smooth in the initial state: its difference is ~1e-13 / eps =
    1e-8 relative at worst), the propagator's RK4 transition (~1e-7 relative, see
    test_uncertainty) and its added integration error estimate (~1e-24 rad^2, against
    entries of 1e-12 (rad/s)^2 and more). Measured: 2.5e-9 (d), 5.5e-9 (omega_B)."""
    params = make_scenario(SCENARIO).estimator_parameters()
    stamps, inertia, internal, r0 = _start(params, _telemetry(bag))
    fields = _fields(inertia, internal)
    omega0 = np.array(params['initial_angular_velocity'])
    full0 = inertia[0, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
    eps_a, eps_w = 1e-6, 1e-5
    r_cases, pi_cases = [r0], [full0 @ omega0 + internal[0]]
    for sign in (1.0, -1.0):
        for i in range(3):
            e = np.zeros(3)
            e[i] = sign * eps_a
            r_cases.append(r0 @ Rotation.from_rotvec(e).as_matrix())
            pi_cases.append(full0 @ omega0 + internal[0])
    for sign in (1.0, -1.0):
        for i in range(3):
            e = np.zeros(3)
            e[i] = sign * eps_w
            r_cases.append(r0)
            pi_cases.append(full0 @ (omega0 + e) + internal[0])
    cases = len(r_cases)
    models = _interval_models(stamps, np.tile(fields, (1, cases)))
    r, pi = _integrate(models, np.array(r_cases), np.array(pi_cases))
    w = _omega(np.broadcast_to(fields[:, None, :], (len(stamps), cases, 9)), pi)
    d = _rotvec(np.broadcast_to(r[:, :1], r.shape), r)       # (N, C, 3) from the nominal
    s_a = (d[:, 1:4] - d[:, 4:7]).transpose(0, 2, 1) / (2 * eps_a)     # (N, 3 d, 3 inputs)
    s_w = (d[:, 7:10] - d[:, 10:13]).transpose(0, 2, 1) / (2 * eps_w)
    sw_a = (w[:, 1:4] - w[:, 4:7]).transpose(0, 2, 1) / (2 * eps_a)
    sw_w = (w[:, 7:10] - w[:, 10:13]).transpose(0, 2, 1) / (2 * eps_w)
    expected_d = ATTITUDE_SIGMA ** 2 * s_a @ s_a.transpose(0, 2, 1) \
        + RATE_SIGMA ** 2 * s_w @ s_w.transpose(0, 2, 1)
    expected_w = ATTITUDE_SIGMA ** 2 * sw_a @ sw_a.transpose(0, 2, 1) \
        + RATE_SIGMA ** 2 * sw_w @ sw_w.transpose(0, 2, 1)
    imu_stamps, cov_d, cov_w = _imu_covariances(replays['initial'])
    assert (imu_stamps == stamps).all()
    worst_d = worst_w = 0.0
    for t in TIMES:
        n = int(round(t * RATE))
        worst_d = max(worst_d, np.abs(cov_d[n] - expected_d[n]).max() / np.abs(cov_d[n]).max())
        # omega_B does not see the attitude; its rate part is 1e-12 (rad/s)^2 and more
        worst_w = max(worst_w, np.abs(cov_w[n] - expected_w[n]).max() / np.abs(cov_w[n]).max())
    print(f'initial-state covariance against central differences: d {worst_d:.1e}, '
          f'omega {worst_w:.1e}')
    assert worst_d < 1e-6 and worst_w < 1e-6


MC_SEEDS = 24
#: Issue 22's bar: mean NEES / 3 within 0.6 to 1.6 at each time. With 24 seeds the sum of
#: d^T P^-1 d is chi-square with 72 degrees of freedom if P is right (95 % range of the
#: mean / 3: 0.70 to 1.35; below 0.4 % outside 0.6..1.6 per time); a P off by 2 in variance
#: fails at each time with probability ~0.9.
NEES_LOW, NEES_HIGH = 0.6, 1.6


def test_telemetry_noise_covariance_by_monte_carlo(bag: Path, replays: dict[str, Path]) -> None:
    """The Imu covariances of the telemetry noise against MC_SEEDS runs of our integration
    on the telemetry plus white noise of the stated levels (seeded): NEES of the attitude
    and of omega_B against the noiseless run."""
    params = make_scenario(SCENARIO).estimator_parameters()
    stamps, inertia, internal, r0 = _start(params, _telemetry(bag))
    omega0 = np.array(params['initial_angular_velocity'])
    rng = np.random.default_rng(2222)
    cases = MC_SEEDS + 1
    noisy_inertia = np.repeat(inertia[:, None, :], cases, axis=1)
    noisy_internal = np.repeat(internal[:, None, :], cases, axis=1)
    noisy_inertia[:, 1:] += INERTIA_NOISE * rng.standard_normal(noisy_inertia[:, 1:].shape)
    noisy_internal[:, 1:] += INTERNAL_NOISE * rng.standard_normal(noisy_internal[:, 1:].shape)
    fields = _fields(noisy_inertia, noisy_internal)                    # (N, C, 9)
    full0 = noisy_inertia[0][:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(cases, 3, 3)
    pi0 = full0 @ omega0 + noisy_internal[0]     # Pi0 = I0 omega0 + L_o0: the first sample's
    models = _interval_models(stamps, fields.reshape(len(stamps), cases * 9))
    r, pi = _integrate(models, np.repeat(r0[None], cases, axis=0), pi0)
    w = _omega(fields, pi)
    d = _rotvec(r[:, 1:], np.broadcast_to(r[:, :1], r[:, 1:].shape))   # R_true = R_pred exp d
    dw = w[:, 1:] - w[:, :1]
    _s, cov_d, cov_w = _imu_covariances(replays['noise'])
    means_d, means_w = [], []
    for t in TIMES:
        n = int(round(t * RATE))
        means_d.append(np.einsum('si,ij,sj->', d[n], np.linalg.inv(cov_d[n]), d[n])
                       / (3 * MC_SEEDS))
        means_w.append(np.einsum('si,ij,sj->', dw[n], np.linalg.inv(cov_w[n]), dw[n])
                       / (3 * MC_SEEDS))
    print('mean NEES / 3 at', TIMES, ': d', np.round(means_d, 3), 'omega_B',
          np.round(means_w, 3))
    assert all(NEES_LOW <= m <= NEES_HIGH for m in means_d), means_d
    assert all(NEES_LOW <= m <= NEES_HIGH for m in means_w), means_w


# ------------------------------------------------------------------ the pipeline's cases
def _feed(pipe: TelemetryPipeline, samples: list[TelemetrySample], bulk: bool) -> Any:
    """Every sample, in one block or half by half; then the end of the stream."""
    from satphase.core.pipeline import Emitted

    out = Emitted()
    if bulk:
        out.extend(pipe.feed_block([s.stamp_ns for s in samples], [s.inertia for s in samples],
                                   [s.internal_momentum for s in samples], 'body'))
    else:
        for k, sample in enumerate(samples):
            out.extend(pipe.add_inertia(sample.stamp_ns, sample.inertia, 'body'), k)
            out.extend(pipe.add_internal_momentum(sample.stamp_ns, sample.internal_momentum,
                                                  'body'), k)
    out.extend(pipe.finish(), len(samples) - 1)
    return out


def _imu_columns(out: Any) -> tuple[list[int], list[int], np.ndarray]:
    blocks = out.imu
    if not blocks:
        return [], [], np.zeros((0, 18))
    return (np.concatenate([b.stamps for b in blocks]).tolist(),
            np.concatenate([b.sources for b in blocks]).tolist(),
            np.concatenate([b.covariance for b in blocks]))


@pytest.mark.parametrize('case', ['lookahead', 'gap_and_rejection', 'momentum_start'])
def test_every_state_gets_its_covariance_once(case: str) -> None:
    """A look-ahead (states released late, the end flushed by finish), a gap and a rejected
    sample, a start from the spatial momentum: every state has its Imu covariance exactly
    once, the block and the per-half feeds give the same (sources too), and the states'
    stamps are the Imu's."""
    scenario = make_scenario(SCENARIO)
    params = dict(scenario.estimator_parameters(), **NOISE, initial_attitude_sigma=1e-5,
                  use_measured_attitude=False)
    samples = scenario.sample(4.0, RATE)
    if case == 'lookahead':
        params['interpolation_lookahead'] = 3
    elif case == 'gap_and_rejection':
        bad = TelemetrySample(samples[25].stamp_ns + 10_000_000, (math.nan,) * 6)
        samples = samples[:14] + samples[20:26] + [bad] + samples[26:]
    else:
        params['angular_momentum'] = [float(c) for c in scenario.initial_momentum()]
        params['initial_angular_velocity'] = []
        params['angular_momentum_sigma'] = 1e-5
    results = {}
    for bulk in (True, False):
        out = _feed(TelemetryPipeline(params), samples, bulk)
        states = out.state_arrays()
        stamps, sources, covariance = _imu_columns(out)
        assert stamps == np.asarray(states.stamps).tolist()
        assert np.isfinite(covariance).all()
        results[bulk] = (stamps, sources, covariance, out.loops)
    assert results[True][0] == results[False][0] and results[True][1] == results[False][1]
    assert (results[True][2] == results[False][2]).all()
    assert results[True][3] == results[False][3]     # theta_m_sigma too


def test_a_reset_starts_the_covariance_afresh_with_the_new_levels() -> None:
    """Noise levels changed at run time take effect at the next reset (as every estimator
    parameter): no Imu before it, Imu after it; a time jump (reset_on_time_jump) restarts
    the propagation from the new run's first sample, its first state's covariance the
    initial sigma again."""
    scenario = make_scenario(SCENARIO)
    params = dict(scenario.estimator_parameters(), use_measured_attitude=False,
                  reset_on_time_jump=True)
    samples = scenario.sample(2.0, RATE)
    pipe = TelemetryPipeline(params)
    first = _feed(pipe, samples, True)
    assert not first.imu
    pipe.set_parameters({'initial_attitude_sigma': 1e-5, **NOISE})
    assert pipe.uncertainty is None          # not before the reset
    _event, flushed = pipe.reset()
    assert pipe.uncertainty is not None and not flushed.imu
    again = _feed(pipe, samples, True)
    stamps, _sources, covariance = _imu_columns(again)
    assert stamps == np.asarray(again.state_arrays().stamps).tolist()
    v = 1e-5 ** 2
    assert covariance[0, :9].tolist() == [v, 0, 0, 0, v, 0, 0, 0, v]
    # a jump back in time: a new run, the propagation from its first sample again
    jumped = _feed(pipe, samples[:30], False)
    assert jumped.time_jumps == [samples[0].stamp_ns]
    stamps, _sources, restarted = _imu_columns(jumped)
    assert stamps == np.asarray(jumped.state_arrays().stamps).tolist()
    assert (restarted == covariance[:len(restarted)]).all()


# ------------------------------------------------------------------ theta_m_sigma
def test_theta_m_sigma_in_the_outputs(replays: dict[str, Path]) -> None:
    """The loops of a replay with noise carry theta_m_sigma on /satphase/loop_phase (read
    back), none without."""
    for name, has in (('noise', True), ('plain', False)):
        loops = [loop for _, data in _messages(replays[name])[TOPIC_LOOP_PHASE]
                 for loop in decode_loop_phase(data)]
        assert loops and all((loop.theta_m_sigma is not None) == has for loop in loops)
    assert all(0.0 < loop.theta_m_sigma < 1e-3 for _, data in  # type: ignore[operator]
               _messages(replays['noise'])[TOPIC_LOOP_PHASE]
               for loop in decode_loop_phase(data))


#: Issue 22's calibration case for the phase: boom deployment at 10 Hz over 300 s (10 loops).
PHASE_SCENARIO = 'antenna_axis3'
PHASE_DURATION = 300.0
PHASE_SEEDS = 24
#: Issue 22's bar: the reported sigma within a factor 1.5 of the seeds' spread, loop by loop.
#: The spread of 24 seeds (the sample standard deviation, 23 degrees of freedom) is within
#: a factor 1.5 of the true sigma but for 0.9 % of draws (chi-square: below 1/1.5 with 0.8 %,
#: above 1.5 with 0.05 %); a sigma without the loop ends' shifts (the attitude term alone,
#: 0.65 of the spread at loop 0 by 96 seeds) or with a wrong sign of a term (1.6) fails.
PHASE_FACTOR = 1.5


@pytest.mark.slow
@pytest.mark.parametrize('attitude_sigma,rate_sigma', [(0.0, 0.0), (1e-5, 0.0), (0.0, 1e-6)],
                         ids=['telemetry_noise', 'with_initial_attitude_error',
                              'with_initial_rate_error'])
def test_theta_m_sigma_by_monte_carlo(attitude_sigma: float, rate_sigma: float) -> None:
    """The real estimator on PHASE_SEEDS seeds of noisy telemetry (and an initial attitude
    or body-rate error drawn per seed): the standard deviation of each loop's theta_m
    against the theta_m_sigma the pipeline reports on the noiseless telemetry. (An initial
    attitude error leaves every phase as it is, to first order and here to the bit: R0
    turns R(t2) R(t1)^T and L alike; the reported sigma is unchanged too.)"""
    scenario = make_scenario(PHASE_SCENARIO)
    params = scenario.estimator_parameters()
    blocks = list(scenario.sample_arrays(PHASE_DURATION, RATE))
    stamps = np.concatenate([b[0] for b in blocks])
    inertia = np.concatenate([b[1] for b in blocks])
    internal = np.concatenate([b[2] for b in blocks])
    pipe = TelemetryPipeline(dict(params, **NOISE, initial_attitude_sigma=attitude_sigma,
                                  initial_angular_velocity_sigma=rate_sigma,
                                  use_measured_attitude=False))
    out = pipe.feed_block(stamps, inertia, internal, 'body')
    out.extend(pipe.finish())
    reported = [loop.theta_m_sigma for loop in out.loops]

    def phases(given: dict[str, Any], inertia: np.ndarray, internal: np.ndarray
               ) -> list[float]:
        estimator = AttitudeEstimator(EstimatorConfig.from_parameters(given))
        block = estimator.feed_block(stamps, inertia, internal)
        loops = [loop for _, record in block.records for loop in record.loops]
        return [loop.theta_m for loop in loops + estimator.finish().loops]

    truth = phases(params, inertia, internal)
    assert len(truth) == len(reported) >= 8
    rng = np.random.default_rng(2200)
    errors = []
    for _seed in range(PHASE_SEEDS):
        d0 = attitude_sigma * rng.standard_normal(3)
        given = dict(params, initial_attitude=(   # R_true = R_given exp(hat d0)
            Rotation.from_quat(params['initial_attitude']) * Rotation.from_rotvec(-d0)
        ).as_quat().tolist())
        given['initial_angular_velocity'] = list(
            np.array(params['initial_angular_velocity']) + rate_sigma * rng.standard_normal(3))
        noisy = phases(given, inertia + INERTIA_NOISE * rng.standard_normal(inertia.shape),
                       internal + INTERNAL_NOISE * rng.standard_normal(internal.shape))
        assert len(noisy) == len(truth)
        errors.append([math.remainder(a - b, 2 * math.pi) for a, b in zip(noisy, truth)])
    spread = np.std(np.array(errors), axis=0, ddof=1)
    ratio = np.array(reported) / spread
    print('theta_m_sigma / seeds\' spread, loop by loop:', ' '.join(f'{r:.2f}' for r in ratio))
    assert ((1.0 / PHASE_FACTOR <= ratio) & (ratio <= PHASE_FACTOR)).all(), ratio
