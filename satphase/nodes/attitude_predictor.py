"""The attitude predictor node: telemetry in, attitude / momentum / loop phase out.

Thin glue around :class:`satphase.core.estimator.AttitudeEstimator` (all physics there):
parameters, QoS, topics, pairing of the two telemetry halves by ``header.stamp`` (the
shared :class:`SamplePairer`), conversions, diagnostics and optional MCAP recording.

Run: ``attitude_predictor --ros-args --params-file config/attitude_predictor.yaml``.
"""

from __future__ import annotations

import gc
import sys
import time
from collections import deque
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from std_srvs.srv import Trigger

from satphase.core.estimator import AttitudeEstimator
from satphase.core.pairing import SamplePairer
from satphase.core.report import LEVEL_ERROR, LEVEL_OK, LEVEL_WARN
from satphase.core.types import REASON_OUT_OF_ORDER, REJECTION_REASONS
from satphase.errors import ParameterError, SatphaseError
from satphase.io.metadata import PARAMETERS_METADATA_NAME
from satphase.nodes import conversions as cv
from satphase.nodes import node_parameters as npar
from satphase.parameters import TOLERATED_PARAMETER_NAMES

NODE_NAME = 'attitude_predictor'
#: Rejection reason of telemetry bytes that do not decode (as the replay counts them).
REASON_MALFORMED = 'malformed'
EXIT_BAD_PARAMETERS = 2
_perf = time.perf_counter_ns


def _qos(depth: int, reliability: str) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=DurabilityPolicy.VOLATILE)


class AttitudePredictor(Node):
    """The node. ``startup_error`` is set (and nothing is wired) if parameters are invalid."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.startup_error: str | None = None
        self._estimator: AttitudeEstimator | None = None
        self._recorder = None
        self._closing = False
        #: main() turns the automatic cyclic GC off and sets this: collect on the timer.
        self.collect_garbage = False
        try:
            self._values = self._declare_all()
            self._config = npar.validate(self._values)
        except ParameterError as err:
            self.startup_error = str(err)
            return
        v = self._values
        self._inertial_frame = v['inertial_frame_id']
        self._closure_gap_warn = float(v['closure_gap_warn'])
        self._reset_on_jump = bool(v['reset_on_time_jump'])
        self._pairing_timeout = float(v['pairing_timeout'])
        self._stale_timeout = float(v['stale_timeout'])
        self._use_lo = bool(v['use_internal_momentum'])

        self._estimator = AttitudeEstimator(self._config)
        self._pairer = SamplePairer(expect_internal_momentum=self._use_lo,
                                    max_pending=int(v['max_pending']))
        self._frames: deque[tuple[int, str]] = deque()   # (stamp, telemetry frame) awaiting output

        # Counters (node side, independent of the estimator's own).
        self._accepted = 0
        self._rejected = {reason: 0 for reason in REJECTION_REASONS + (REASON_MALFORMED,)}
        self._callback_errors = 0
        self._busy_ns = 0            # wall time inside the telemetry callbacks
        self._estimator_ns = 0       # of which inside AttitudeEstimator.feed
        self._messages_in = 0
        self._loops_closed = 0
        self._last_stamp_ns: int | None = None
        self._last_loop = None
        self._resets = 0
        self._pair_progress = 0
        # Per-period snapshots for /diagnostics.
        # (t, messages, accepted, rejected, busy ns, estimator ns) at the last /diagnostics
        self._period_mark = (time.monotonic(), 0, 0, 0, 0, 0)
        self._last_input_mono = time.monotonic()
        self._ever_input = False
        self._progress_mark = (0, time.monotonic())
        self._pending_since = 0.0   # monotonic s when the pairer last went from empty to not

        qos = _qos(int(v['qos_depth']), v['qos_reliability'])
        record_path = v['record_path']
        if record_path:
            try:
                self._open_recorder(record_path)
            except (SatphaseError, OSError) as err:
                self.startup_error = (f"parameter 'record_path': cannot record to "
                                      f'{record_path!r}: {err}')
                return
        self._pub_attitude = self.create_publisher(QuaternionStamped, cv.TOPIC_ATTITUDE, qos)
        self._pub_momentum = self.create_publisher(Vector3Stamped, cv.TOPIC_BODY_MOMENTUM, qos)
        self._pub_omega = self.create_publisher(Vector3Stamped, cv.TOPIC_ANGULAR_VELOCITY, qos)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pub_loop = self.create_publisher(DiagnosticArray, cv.TOPIC_LOOP_PHASE, latched)
        self._pub_diag = self.create_publisher(DiagnosticArray, cv.TOPIC_DIAGNOSTICS, 10)
        # Raw subscriptions: the CDR bytes are decoded by satphase.io (faster than rclpy
        # message objects, and the very bytes a recording stores).
        self._sub_inertia = self.create_subscription(
            InertiaStamped, cv.TOPIC_INERTIA, self._on_inertia, qos, raw=True)
        self._sub_momentum = None
        if self._use_lo:
            self._sub_momentum = self.create_subscription(
                Vector3Stamped, cv.TOPIC_INTERNAL_MOMENTUM, self._on_momentum, qos, raw=True)
        self._reset_srv = self.create_service(Trigger, '~/reset', self._on_reset)
        self._diag_timer = self.create_timer(float(v['diagnostics_period']), self._on_diagnostics)
        self._pair_timer = self.create_timer(self._pair_timer_period(), self._on_pairing_timer)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(
            f'predicting attitude from {cv.TOPIC_INERTIA}'
            + (f' + {cv.TOPIC_INTERNAL_MOMENTUM}' if self._use_lo else ' (L_o = 0)')
            + f"; integrator {self._config.integrator}, QoS {v['qos_reliability']} "
              f"depth {v['qos_depth']}" + (f'; recording to {record_path}' if record_path else ''))

    # ----------------------------------------------------------------- parameters
    def _declare_all(self) -> dict[str, Any]:
        values: dict[str, Any] = {}
        for spec in npar.ALL_SPECS.values():
            default = spec.default
            if default is None:
                default = Parameter.Type.DOUBLE_ARRAY
            try:
                param = self.declare_parameter(spec.name, default, spec.descriptor())
            except InvalidParameterTypeException as err:
                raise ParameterError(spec.name,
                                     f'wrong type ({_type_hint(spec)}): {err}') from None
            except InvalidParameterValueException as err:
                raise ParameterError(spec.name, f'invalid value: {err}') from None
            except ParameterException as err:
                raise ParameterError(spec.name, str(err)) from None
            values[spec.name] = npar.normalise(spec.name, param.value)
        return values

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self._values)
        for p in params:
            if p.name not in npar.ALL_SPECS:
                continue
            spec = npar.ALL_SPECS[p.name]
            if spec.read_only:
                return SetParametersResult(successful=False,
                                           reason=f"parameter '{p.name}' is read-only")
            candidate[p.name] = npar.normalise(p.name, p.value)
        try:
            npar.validate(candidate)
        except ParameterError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        changed_estimator = []
        for p in params:
            if p.name not in npar.ALL_SPECS:
                continue
            self._values[p.name] = npar.normalise(p.name, p.value)
            if p.name in npar.ESTIMATOR_NAMES:
                changed_estimator.append(p.name)
            elif p.name == 'closure_gap_warn':
                self._closure_gap_warn = float(p.value)
            elif p.name == 'reset_on_time_jump':
                self._reset_on_jump = bool(p.value)
            elif p.name == 'pairing_timeout':
                self._pairing_timeout = float(p.value)
                self._pair_timer.cancel()
                self.destroy_timer(self._pair_timer)
                self._pair_timer = self.create_timer(self._pair_timer_period(),
                                                     self._on_pairing_timer)
            elif p.name == 'stale_timeout':
                self._stale_timeout = float(p.value)
            elif p.name == 'diagnostics_period':
                self._diag_timer.cancel()
                self.destroy_timer(self._diag_timer)
                self._diag_timer = self.create_timer(float(p.value), self._on_diagnostics)
        if changed_estimator:
            self.get_logger().info(
                f"estimator parameters {', '.join(changed_estimator)} changed: "
                'they take effect at the next reset (~/reset)')

    def _pair_timer_period(self) -> float:
        return max(1e-3, min(0.25, self._pairing_timeout / 4.0))

    # ----------------------------------------------------------------- telemetry
    def _on_inertia(self, data: bytes) -> None:
        t0 = _perf()
        try:
            self._messages_in += 1
            if self._recorder is not None:
                self._record(cv.TOPIC_INERTIA, data)
            try:
                stamp_ns, inertia, frame = cv.inertia_from_cdr(data)
            except cv.CdrError as err:
                self._malformed(cv.TOPIC_INERTIA, err)
                return
            if not self._pairer.pending_count:
                self._pending_since = time.monotonic()
            samples, dropped = self._pairer.add_inertia(stamp_ns, inertia, frame)
            if dropped:
                self._count_dropped(dropped)
            for sample in samples:
                self._feed(sample, frame)
        except Exception as err:  # noqa: BLE001 - a callback never raises
            self._callback_failed('inertia', err)
        self._busy_ns += _perf() - t0

    def _on_momentum(self, data: bytes) -> None:
        t0 = _perf()
        try:
            self._messages_in += 1
            if self._recorder is not None:
                self._record(cv.TOPIC_INTERNAL_MOMENTUM, data)
            try:
                stamp_ns, momentum, frame = cv.vector_from_cdr(data)
            except cv.CdrError as err:
                self._malformed(cv.TOPIC_INTERNAL_MOMENTUM, err)
                return
            if not self._pairer.pending_count:
                self._pending_since = time.monotonic()
            samples, dropped = self._pairer.add_internal_momentum(stamp_ns, momentum, frame)
            if dropped:
                self._count_dropped(dropped)
            for sample in samples:
                self._feed(sample, frame)
        except Exception as err:  # noqa: BLE001
            self._callback_failed('internal_momentum', err)
        self._busy_ns += _perf() - t0

    def _malformed(self, topic: str, err: Exception) -> None:
        self._rejected[REASON_MALFORMED] = self._rejected.get(REASON_MALFORMED, 0) + 1
        self.get_logger().warning(f'malformed message on {topic} rejected: {err}',
                                  throttle_duration_sec=1.0)

    def _feed(self, sample, frame: str) -> None:
        """One paired sample through the estimator (the replay's TelemetryPipeline rules)."""
        self._pair_progress += 1
        est = self._estimator
        t0 = _perf()
        result = est.feed(sample)
        self._estimator_ns += _perf() - t0
        if (not result.accepted and result.reason == REASON_OUT_OF_ORDER
                and self._reset_on_jump):
            self.get_logger().warning(
                f'stamp {sample.stamp_ns} ns not after the last one: resetting '
                '(reset_on_time_jump)', throttle_duration_sec=1.0)
            self._reset_estimator('time jump')
            result = est.feed(sample)
        if not result.accepted:
            reason = result.reason or 'rejected'
            self._rejected[reason] = self._rejected.get(reason, 0) + 1
            self.get_logger().warning(
                f'sample at {sample.stamp_ns} ns rejected ({reason}): {result.detail}',
                throttle_duration_sec=1.0)
            return
        self._accepted += 1
        self._last_stamp_ns = sample.stamp_ns
        self._frames.append((sample.stamp_ns, frame))
        self._publish(result)

    def _frame_of(self, stamp_ns: int) -> str:
        """The telemetry frame of the sample that produced the state at ``stamp_ns``."""
        frames = self._frames
        while frames:
            stamp, frame = frames[0]
            if stamp > stamp_ns:
                break
            frames.popleft()
            if stamp == stamp_ns:
                return frame or 'body'
        return 'body'

    def _publish(self, result) -> None:
        inertial = self._inertial_frame
        rec = self._recorder
        pub_att, pub_mom, pub_omg = self._pub_attitude, self._pub_momentum, self._pub_omega
        for state in result.states:
            att, mom, omg = cv.state_to_cdr(state, inertial, self._frame_of(state.stamp_ns))
            if not self._closing:
                pub_att.publish(att)
                pub_mom.publish(mom)
                pub_omg.publish(omg)
            if rec is not None:
                now = self.get_clock().now().nanoseconds
                rec.write(cv.TOPIC_ATTITUDE, now, att)
                rec.write(cv.TOPIC_BODY_MOMENTUM, now, mom)
                rec.write(cv.TOPIC_ANGULAR_VELOCITY, now, omg)
        for loop in result.loops:
            self._loops_closed += 1
            self._last_loop = loop
            data = cv.loop_to_cdr(loop, self._closure_gap_warn)
            if not self._closing:
                self._pub_loop.publish(data)
            if rec is not None:
                rec.write(cv.TOPIC_LOOP_PHASE, self.get_clock().now().nanoseconds, data)

    def _count_dropped(self, dropped) -> None:
        for rejection in dropped:
            self._rejected[rejection.reason] = self._rejected.get(rejection.reason, 0) + 1
        last = dropped[-1]
        self.get_logger().warning(
            f'{len(dropped)} telemetry half/halves dropped ({last.reason}), last at '
            f'{last.stamp_ns} ns: {last.detail}', throttle_duration_sec=1.0)

    def _callback_failed(self, what: str, err: Exception) -> None:
        self._callback_errors += 1
        self.get_logger().error(f'{what} callback failed ({type(err).__name__}: {err}); '
                                f'{self._callback_errors} failure(s) so far',
                                throttle_duration_sec=1.0)

    # ----------------------------------------------------------------- reset
    def _reset_estimator(self, why: str) -> None:
        """Flush outputs held by a look-ahead, then re-initialise from the current parameters
        at the next sample (the replay's time-jump rule; run-time changes apply here)."""
        est = self._estimator
        self._publish(est.finish())
        self._config = npar.estimator_config(self._values)
        est.reset(self._config)
        self._frames.clear()
        self._last_stamp_ns = None
        self._resets += 1
        self.get_logger().info(f'estimator re-initialised ({why})')

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            self._pairer.reset()
            self._reset_estimator('~/reset')
            response.success = True
            response.message = ('estimator re-initialised from the current parameters; it '
                                'starts again at the next sample')
        except Exception as err:  # noqa: BLE001 - a callback never raises
            response.success = False
            response.message = f'reset failed: {err}'
            self._callback_failed('reset', err)
        return response

    # ----------------------------------------------------------------- timers
    def _on_pairing_timer(self) -> None:
        if self.collect_garbage:
            gc.collect()
        try:
            now = time.monotonic()
            progress, since = self._progress_mark
            if self._pair_progress != progress:
                self._progress_mark = (self._pair_progress, now)
                return
            # A half waits pairing_timeout from when it (or the oldest waiting one) came,
            # not from the last completed pair: after a pause, a fresh half is not stale.
            if self._pairer.pending_count and \
                    now - max(since, self._pending_since) >= self._pairing_timeout:
                dropped = self._pairer.drop_all()
                self._count_dropped(dropped)
                self._progress_mark = (self._pair_progress, now)
        except Exception as err:  # noqa: BLE001
            self._callback_failed('pairing timer', err)

    def _on_diagnostics(self) -> None:
        try:
            self._pub_diag.publish(self._diagnostics())
        except Exception as err:  # noqa: BLE001
            self._callback_failed('diagnostics', err)

    def _diagnostics(self) -> DiagnosticArray:
        now = time.monotonic()
        rejected_total = sum(self._rejected.values())
        t0, msgs0, acc0, rej0, busy0, est0 = self._period_mark
        self._period_mark = (now, self._messages_in, self._accepted, rejected_total,
                             self._busy_ns, self._estimator_ns)
        period = max(now - t0, 1e-9)
        d_msgs = self._messages_in - msgs0
        if d_msgs:
            self._last_input_mono = now
            self._ever_input = True
        d_acc = self._accepted - acc0
        d_rej = rejected_total - rej0
        halves = 2 if self._use_lo else 1
        rate = d_msgs / halves / period
        silent = now - self._last_input_mono
        loop = self._last_loop
        level, notes = LEVEL_OK, []
        if self._estimator is None:
            level, notes = LEVEL_ERROR, ['estimator not initialised: invalid parameters']
        elif d_rej and not d_acc:
            level = LEVEL_ERROR
            notes.append(f'every sample in the last {period:.1f} s rejected ({d_rej})')
        else:
            if d_rej:
                level = LEVEL_WARN
                notes.append(f'{d_rej} sample(s) rejected in the last {period:.1f} s')
            if loop is not None and loop.closure_gap > self._closure_gap_warn:
                level = LEVEL_WARN
                notes.append(f'last loop closure gap {loop.closure_gap:.3e} rad above '
                             f'{self._closure_gap_warn:g}')
            if silent >= self._stale_timeout:
                level = LEVEL_WARN
                notes.append(f'no telemetry for {silent:.1f} s' if self._ever_input
                             else f'no telemetry received yet ({silent:.1f} s)')
        if not notes:
            notes.append(f'estimating at {rate:.1f} Hz, {self._loops_closed} loop(s) closed')
        values = [
            ('samples_accepted', str(self._accepted)),
            ('samples_rejected', str(rejected_total)),
        ]
        values += [(f'rejected_{reason}', str(n)) for reason, n in sorted(self._rejected.items())]
        values += [
            ('input_rate_hz', f'{rate:.3f}'),
            ('accepted_last_period', str(d_acc)),
            ('rejected_last_period', str(d_rej)),
            ('last_stamp_ns', 'n/a' if self._last_stamp_ns is None else str(self._last_stamp_ns)),
            ('last_stamp_s', 'n/a' if self._last_stamp_ns is None
             else f'{self._last_stamp_ns * 1e-9:.9f}'),
            ('seconds_since_telemetry', f'{silent:.3f}'),
            ('loops_closed', str(self._loops_closed)),
            ('last_theta_m', 'n/a' if loop is None else repr(loop.theta_m)),
            ('last_closure_gap', 'n/a' if loop is None else repr(loop.closure_gap)),
            ('pending_halves', str(self._pairer.pending_count)),
            ('busy_fraction', f'{(self._busy_ns - busy0) * 1e-9 / period:.3f}'),
            ('us_per_sample', f'{(self._busy_ns - busy0) * 1e-3 / max(d_acc, 1):.1f}'
             if d_acc else 'n/a'),
            ('estimator_us_per_sample', f'{(self._estimator_ns - est0) * 1e-3 / d_acc:.1f}'
             if d_acc else 'n/a'),
            ('resets', str(self._resets)),
            ('callback_errors', str(self._callback_errors)),
        ]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [cv.diagnostic_status(level, f'{self.get_name()}: estimator',
                                           '; '.join(notes), self.get_fully_qualified_name(),
                                           values)]
        return msg

    # ----------------------------------------------------------------- recording
    def _open_recorder(self, path: str) -> None:
        from satphase.io.definitions import definition_for
        from satphase.io.writer import BagWriter

        writer = BagWriter(path)
        try:
            topics = [(cv.TOPIC_INERTIA, cv.TYPE_INERTIA_STAMPED),
                      (cv.TOPIC_ATTITUDE, cv.TYPE_QUATERNION_STAMPED),
                      (cv.TOPIC_BODY_MOMENTUM, cv.TYPE_VECTOR3_STAMPED),
                      (cv.TOPIC_ANGULAR_VELOCITY, cv.TYPE_VECTOR3_STAMPED),
                      (cv.TOPIC_LOOP_PHASE, cv.TYPE_DIAGNOSTIC_ARRAY)]
            if self._use_lo:
                topics.insert(1, (cv.TOPIC_INTERNAL_MOMENTUM, cv.TYPE_VECTOR3_STAMPED))
            for topic, type_name in topics:
                writer.add_topic(topic, type_name, definition_for(type_name))
            writer.add_metadata(PARAMETERS_METADATA_NAME, recorded_parameters(self._values))
        except BaseException:
            writer.close()
            raise
        self._recorder = writer

    def _record(self, topic: str, data: bytes) -> None:
        self._recorder.write(topic, self.get_clock().now().nanoseconds, data)

    def close(self) -> None:
        """Record the outputs a look-ahead still holds (as the replay does), close the bag."""
        if self._recorder is not None:
            self._closing = True
            try:
                if self._estimator is not None:
                    self._publish(self._estimator.finish())
            except Exception as err:  # noqa: BLE001
                self.get_logger().error(f'flushing the last outputs failed: {err}')
            try:
                self._recorder.close()
            except Exception as err:  # noqa: BLE001
                self.get_logger().error(f'closing the recording failed: {err}')
            self._recorder = None

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def recorded_parameters(values: dict[str, Any]) -> dict[str, str]:
    """The ``satphase.parameters`` metadata record: estimator parameters plus the node
    parameters the replay tolerates (satphase.parameters.TOLERATED_PARAMETER_NAMES)."""
    from satphase.io.metadata import parameters_metadata

    kept = {name: npar.normalise(name, value) for name, value in values.items()
            if name in npar.ESTIMATOR_NAMES or name in TOLERATED_PARAMETER_NAMES}
    return parameters_metadata(kept)


def _type_hint(spec: npar.ParamSpec) -> str:
    return {npar._D: 'a floating-point number, e.g. 1.0 not 1',
            npar._I: 'an integer', npar._S: 'a string', npar._B: 'true or false',
            npar._DA: 'a list of floating-point numbers, e.g. [0.0, 0.0, 1.0]'}.get(spec.type, '?')


def spin_node(node: Node, until=None, timeout_sec: float = 0.1) -> None:
    """Spin ``node`` with the EventsExecutor (fast) until shutdown or ``until()`` is true."""
    try:
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    except ImportError:  # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok(context=node.context) and not (until is not None and until()):
            executor.spin_once(timeout_sec=timeout_sec)
    finally:
        executor.remove_node(node)
        executor.shutdown()


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = AttitudePredictor()
        if node.startup_error is not None:
            node.get_logger().error(f'invalid parameters, not starting: {node.startup_error}')
            code = EXIT_BAD_PARAMETERS
        else:
            # Start-up objects out of the collector's way, and the cyclic collector run on a
            # timer instead of at arbitrary allocations on the hot path (the hot path makes
            # no reference cycles; a full collection of what is left takes ~0.1 ms).
            gc.collect()
            gc.freeze()
            gc.disable()
            node.collect_garbage = True
            spin_node(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
