"""The attitude predictor node: telemetry in, attitude / momentum / loop phase out.

Thin glue around :class:`satphase.core.pipeline.TelemetryPipeline`, the very pipeline the
offline replay runs (pairing, frames, resets, rejections and physics all live there): this
node holds parameters, QoS and topics, hands each message's CDR bytes to
:func:`satphase.io.telemetry.feed_message` (a block of one message, the replay's path),
publishes and records what comes out, and reports health on ``/diagnostics``. A
``~/reset`` call and every accepted run-time parameter change are published on
``/satphase/events`` and recorded, so a replay reproduces them.
With a noise level stated (``inertia_noise`` and the other four of issue 22), every state
also comes on ``/satphase/imu`` (sensor_msgs/Imu) with its covariance.
An optional ``/satphase/measured_attitude`` (a star tracker) is checked against the
prediction: ``/satphase/attitude_residual`` per measurement, ``/satphase/loop_check`` per
loop, and ``/diagnostics`` warns above ``attitude_residual_warn`` / ``phase_residual_warn``.

Run: ``attitude_predictor --ros-args --params-file config/attitude_predictor.yaml``.
"""

from __future__ import annotations

import gc
import sys
import time
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped, QuaternionStamped, Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks, UnsupportedEventTypeError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger

from satphase.core.kernel import active_kernel
from satphase.core.parameters import NODE_NAME, predictor_spec
from satphase.core.pipeline import Emitted, PipelineEvent, TelemetryPipeline
from satphase.core.report import LEVEL_ERROR, LEVEL_OK, LEVEL_WARN
from satphase.core.types import KIND_LOOP, MEASUREMENT_REJECTION_REASONS, REJECTION_REASONS
from satphase.errors import ParameterError, SatphaseError
from satphase.io.messages import (STATE_TOPICS, TOPIC_ANGULAR_VELOCITY, TOPIC_ATTITUDE,
                                  TOPIC_ATTITUDE_RESIDUAL, TOPIC_BODY_MOMENTUM, TOPIC_DIAGNOSTICS,
                                  TOPIC_EVENTS, TOPIC_IMU, TOPIC_INERTIA, TOPIC_INTERNAL_MOMENTUM,
                                  TOPIC_LOOP_CHECK, TOPIC_LOOP_PHASE, TOPIC_MEASURED_ATTITUDE,
                                  TOPIC_TYPES, encode_diagnostic_array, encode_event)
from satphase.io.telemetry import encode_outputs, feed_message
from satphase.nodes.node_parameters import declare_parameters, recorded_parameters, to_plain
from satphase.nodes.spin import spin_node

EXIT_BAD_PARAMETERS = 2
_perf = time.perf_counter_ns
#: History kept for late joiners of the latched topics (loop phases, events).
_LATCHED_DEPTH = 100
#: Seconds between the full cyclic collections (the young generations go on every pairing
#: timer tick); see AttitudePredictor._collect_garbage.
_FULL_COLLECT_S = 60.0


def _qos(depth: int, reliability: str) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
        durability=DurabilityPolicy.VOLATILE)


def _latched(depth: int) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class AttitudePredictor(Node):
    """The node. ``startup_error`` is set (and nothing is wired) if parameters are invalid."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.startup_error: str | None = None
        self._pipeline: TelemetryPipeline | None = None
        self._recorder: Any = None
        self._closing = False
        #: main() turns the automatic cyclic GC off and sets this: collect on the timer.
        self.collect_garbage = False
        self._full_collect_mono = time.monotonic()
        try:
            values = declare_parameters(self)
            self._pipeline = TelemetryPipeline(values)
        except ParameterError as err:
            self.startup_error = str(err)
            return
        v = self._pipeline.parameters
        self._inertial_frame = str(v['inertial_frame_id'])

        # Node-side counters (the pipeline counts samples, rejections, loops, resets).
        self._callback_errors = 0
        self._busy_ns = 0            # wall time inside the telemetry callbacks
        self._pipeline_ns = 0        # of which inside the pipeline (pairing + estimator)
        self._messages_in = 0
        # (t, messages, accepted, rejected, busy ns, pipeline ns) at the last /diagnostics
        self._period_mark = (time.monotonic(), 0, 0, 0, 0, 0)
        self._last_input_mono = time.monotonic()
        self._ever_input = False
        self._progress_mark = (0, time.monotonic())
        self._measured_in = 0
        self._residual_warnings_mark = 0   # residual warnings counted at the last /diagnostics
        self._pending_since = 0.0   # monotonic s when the pairer last went from empty to not

        qos = _qos(int(v['qos_depth']), str(v['qos_reliability']))
        record_path = str(v['record_path'])
        if record_path:
            try:
                self._open_recorder(record_path)
            except (SatphaseError, OSError) as err:
                self.startup_error = (f"parameter 'record_path': cannot record to "
                                      f'{record_path!r}: {err}')
                return
        # Each state's outputs are encoded and published only for topics somebody subscribes
        # to (unless recording: the recording has them all). They are volatile, so a
        # subscriber misses nothing by it; the count follows the matched events.
        self._state_subscribers: dict[str, int] = {}
        self._listened_state_topics: tuple[str, ...] = STATE_TOPICS
        self._output_publishers = {
            TOPIC_ATTITUDE: self._state_publisher(QuaternionStamped, TOPIC_ATTITUDE, qos),
            TOPIC_BODY_MOMENTUM: self._state_publisher(Vector3Stamped, TOPIC_BODY_MOMENTUM, qos),
            TOPIC_ANGULAR_VELOCITY: self._state_publisher(Vector3Stamped, TOPIC_ANGULAR_VELOCITY,
                                                          qos),
            TOPIC_LOOP_PHASE: self.create_publisher(DiagnosticArray, TOPIC_LOOP_PHASE,
                                                    _latched(10)),
            TOPIC_ATTITUDE_RESIDUAL: self.create_publisher(Vector3Stamped,
                                                           TOPIC_ATTITUDE_RESIDUAL, qos),
            TOPIC_LOOP_CHECK: self.create_publisher(DiagnosticArray, TOPIC_LOOP_CHECK,
                                                    _latched(10)),
            # Each state with its covariance, published only when a noise level is stated
            # (docs/outputs.md): advertised always, so a run-time change can turn it on.
            TOPIC_IMU: self.create_publisher(Imu, TOPIC_IMU, qos),
        }
        self._pub_events = self.create_publisher(DiagnosticArray, TOPIC_EVENTS,
                                                 _latched(_LATCHED_DEPTH))
        self._pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)
        # Raw subscriptions: the CDR bytes are decoded by satphase.io (faster than rclpy
        # message objects, and the very bytes a recording stores).
        self._sub_inertia = self.create_subscription(
            InertiaStamped, TOPIC_INERTIA, self._on_inertia, qos, raw=True)
        self._sub_momentum = None
        if self._pipeline.expect_internal_momentum:
            self._sub_momentum = self.create_subscription(
                Vector3Stamped, TOPIC_INTERNAL_MOMENTUM, self._on_momentum, qos, raw=True)
        self._sub_measured = None
        if self._pipeline.expect_measured_attitude:
            self._sub_measured = self.create_subscription(
                QuaternionStamped, TOPIC_MEASURED_ATTITUDE, self._on_measured, qos, raw=True)
        self._reset_srv = self.create_service(Trigger, '~/reset', self._on_reset)
        self._diag_timer = self.create_timer(float(v['diagnostics_period']), self._on_diagnostics)
        self._pair_timer = self.create_timer(self._pair_timer_period(), self._on_pairing_timer)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(
            f'predicting attitude from {TOPIC_INERTIA}'
            + (f' + {TOPIC_INTERNAL_MOMENTUM}' if self._sub_momentum else ' (L_o = 0)')
            + (f', checked against {TOPIC_MEASURED_ATTITUDE}' if self._sub_measured else '')
            + f'; integrator {self._pipeline.config.integrator}, kernel '
              f'{active_kernel(self._pipeline.config.kernel)}, QoS {v["qos_reliability"]} '
              f"depth {v['qos_depth']}" + (f'; recording to {record_path}' if record_path else ''))

    def _state_publisher(self, msg_type: Any, topic: str, qos: QoSProfile) -> Any:
        """A publisher of one of :data:`STATE_TOPICS`, its subscribers counted."""
        try:
            publisher = self.create_publisher(
                msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(
                    matched=lambda info: self._on_matched(
                        topic, int(info.current_count))))  # type: ignore[attr-defined]
        except UnsupportedEventTypeError:   # an rmw without matched events: always publish
            return self.create_publisher(msg_type, topic, qos)
        self._on_matched(topic, publisher.get_subscription_count())
        return publisher

    def _on_matched(self, topic: str, subscribers: int) -> None:
        self._state_subscribers[topic] = subscribers
        self._listened_state_topics = tuple(t for t in STATE_TOPICS
                                            if self._state_subscribers.get(t, 1) > 0)

    @property
    def pipeline(self) -> TelemetryPipeline:
        """The pipeline (only after a successful start-up)."""
        assert self._pipeline is not None
        return self._pipeline

    # ----------------------------------------------------------------- parameters
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate only (ros2/demos: validate in on-set, apply in post-set)."""
        changes = {p.name: to_plain(p.name, p.value) for p in params}
        try:
            self.pipeline.check_parameters(_known(changes))
        except ParameterError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        changes = _known({p.name: to_plain(p.name, p.value) for p in params})
        if not changes:
            return
        try:
            event = self.pipeline.set_parameters(changes, reason='set_parameters')
            self._publish_event(event)
            if 'pairing_timeout' in changes:
                self._pair_timer.cancel()
                self.destroy_timer(self._pair_timer)
                self._pair_timer = self.create_timer(self._pair_timer_period(),
                                                     self._on_pairing_timer)
            if 'diagnostics_period' in changes:
                self._diag_timer.cancel()
                self.destroy_timer(self._diag_timer)
                self._diag_timer = self.create_timer(float(changes['diagnostics_period']),
                                                     self._on_diagnostics)
            waiting = [n for n in changes if predictor_spec(n).layer == 'estimator']
            if waiting:
                self.get_logger().info(
                    f"estimator parameters {', '.join(waiting)} changed: they take effect at "
                    'the next reset (~/reset)')
        except Exception as err:  # noqa: BLE001 - a callback never raises
            self._callback_failed('parameter change', err)

    def _pair_timer_period(self) -> float:
        return max(1e-3, min(0.25, float(self.pipeline.parameters['pairing_timeout']) / 4.0))

    # ----------------------------------------------------------------- telemetry
    def _on_inertia(self, data: bytes) -> None:
        self._on_telemetry(TOPIC_INERTIA, data)

    def _on_momentum(self, data: bytes) -> None:
        self._on_telemetry(TOPIC_INTERNAL_MOMENTUM, data)

    def _on_telemetry(self, topic: str, data: bytes) -> None:
        t0 = _perf()
        try:
            self._messages_in += 1
            if self._recorder is not None:
                self._record(topic, data)
            pipeline = self.pipeline
            if not pipeline.pending_count:
                self._pending_since = time.monotonic()
            t1 = _perf()
            emitted = feed_message(pipeline, topic, data)
            self._pipeline_ns += _perf() - t1
            self._publish(emitted)
        except Exception as err:  # noqa: BLE001 - a callback never raises
            self._callback_failed(topic, err)
        self._busy_ns += _perf() - t0

    def _on_measured(self, data: bytes) -> None:
        try:
            self._measured_in += 1
            if self._recorder is not None:
                self._record(TOPIC_MEASURED_ATTITUDE, data)
            self._publish(feed_message(self.pipeline, TOPIC_MEASURED_ATTITUDE, data))
        except Exception as err:  # noqa: BLE001 - a callback never raises
            self._callback_failed(TOPIC_MEASURED_ATTITUDE, err)

    def _publish(self, emitted: Emitted) -> None:
        """Publish (and record) what the pipeline emitted; log what it rejected."""
        if emitted.rejections:
            last = emitted.rejections[-1]
            self._log('warning', f'{len(emitted.rejections)} rejected ({last.reason}), last at '
                                 f'{last.stamp_ns} ns: {last.detail}')
        for stamp in emitted.time_jumps:
            self._log('warning', f'stamp {stamp} ns not after the last one: estimator reset '
                                 '(reset_on_time_jump)')
        if not emitted:
            return
        rec = self._recorder
        now = self.get_clock().now().nanoseconds if rec is not None else 0
        publishers = self._output_publishers
        pipeline = self.pipeline
        listened = self._listened_state_topics
        outputs = encode_outputs(emitted, self._inertial_frame, pipeline.closure_gap_warn,
                                 pipeline.measured.phase_residual_warn,
                                 STATE_TOPICS if rec is not None else listened,
                                 pipeline.measured.warn_sigmas)
        # Everything is published (each state's attitude first) before anything is recorded:
        # the recorder's work never delays a subscriber.
        if not self._closing:
            everything = rec is None or len(listened) == len(STATE_TOPICS)
            try:
                for topic, _stamp, data in outputs:
                    if everything or topic in listened or topic not in STATE_TOPICS:
                        publishers[topic].publish(data)
            except Exception:   # noqa: BLE001 - a signal shut the context down: record on
                if rclpy.ok(context=self.context):
                    raise
                self._closing = True
        if rec is not None:
            for topic, _stamp, data in outputs:
                rec.write(topic, now, data)

    def _publish_event(self, event: PipelineEvent) -> None:
        now = self.get_clock().now().nanoseconds
        data = encode_event(now, event, self.get_fully_qualified_name())
        if self._recorder is not None:
            self._recorder.write(TOPIC_EVENTS, now, data)
        self._pub_events.publish(data)

    def _log(self, level: str, text: str) -> None:
        """Log through the node (throttled), or to stderr once a signal has shut the context
        down (the flush at shutdown: rcl could no longer publish it to /rosout)."""
        if rclpy.ok(context=self.context):
            getattr(self.get_logger(), level)(text, throttle_duration_sec=1.0)
        else:
            sys.stderr.write(f'[{level.upper()}] [{self.get_name()}]: {text}\n')

    def _callback_failed(self, what: str, err: Exception) -> None:
        self._callback_errors += 1
        if not rclpy.ok(context=self.context):
            return   # a signal shut the context down under the callback: not its failure
        self.get_logger().error(f'{what} callback failed ({type(err).__name__}: {err}); '
                                f'{self._callback_errors} failure(s) so far',
                                throttle_duration_sec=1.0)

    # ----------------------------------------------------------------- reset
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            event, flushed = self.pipeline.reset('~/reset')
            self._publish(flushed)
            self._publish_event(event)
            self.get_logger().info('estimator re-initialised (~/reset)')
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
            self._collect_garbage()
        try:
            now = time.monotonic()
            pipeline = self.pipeline
            # Pairing progress: samples accepted or rejected since the last tick (derived from
            # the pipeline's counters, so the telemetry callbacks keep no count of their own).
            current = pipeline.samples + pipeline.rejected
            progress, since = self._progress_mark
            if current != progress:
                self._progress_mark = (current, now)
                return
            # A half waits pairing_timeout from when it (or the oldest waiting one) came,
            # not from the last completed pair: after a pause, a fresh half is not stale.
            timeout = float(pipeline.parameters['pairing_timeout'])
            if pipeline.pending_count and now - max(since, self._pending_since) >= timeout:
                self._publish(pipeline.drop_pending())
                self._progress_mark = (pipeline.samples + pipeline.rejected, now)
        except Exception as err:  # noqa: BLE001
            self._callback_failed('pairing timer', err)

    def _collect_garbage(self) -> None:
        """The young generations on every tick (tens of us: what the last tick's samples
        made); everything only every _FULL_COLLECT_S. A full collection traverses the
        measured check's whole prediction history (a minute of substeps: ms at 1 kHz), which
        at every tick would stall several samples in each second."""
        now = time.monotonic()
        if now - self._full_collect_mono >= _FULL_COLLECT_S:
            self._full_collect_mono = now
            gc.collect()
        else:
            gc.collect(1)

    def _on_diagnostics(self) -> None:
        try:
            self._pub_diag.publish(self._diagnostics())
        except Exception as err:  # noqa: BLE001
            self._callback_failed('diagnostics', err)

    def _diagnostics(self) -> bytes:
        now = time.monotonic()
        pipe = self.pipeline
        v = pipe.parameters
        accepted, rejected_total = pipe.samples, pipe.rejected
        t0, msgs0, acc0, rej0, busy0, pipe0 = self._period_mark
        self._period_mark = (now, self._messages_in, accepted, rejected_total,
                             self._busy_ns, self._pipeline_ns)
        period = max(now - t0, 1e-9)
        d_msgs = self._messages_in - msgs0
        if d_msgs:
            self._last_input_mono = now
            self._ever_input = True
        d_acc = accepted - acc0
        d_rej = rejected_total - rej0
        halves = 2 if pipe.expect_internal_momentum else 1
        rate = d_msgs / halves / period
        silent = now - self._last_input_mono
        loop = pipe.last_loop
        gap_warn = pipe.closure_gap_warn
        level, notes = LEVEL_OK, []
        if d_rej and not d_acc:
            level = LEVEL_ERROR
            notes.append(f'every sample in the last {period:.1f} s rejected ({d_rej})')
        else:
            if d_rej:
                level = LEVEL_WARN
                notes.append(f'{d_rej} sample(s) rejected in the last {period:.1f} s')
            # An open arc's gap is its chord (closed by the geodesic on purpose), not an error.
            if loop is not None and loop.kind == KIND_LOOP and loop.closure_gap > gap_warn:
                level = LEVEL_WARN
                notes.append(f'last loop closure gap {loop.closure_gap:.3e} rad above '
                             f'{gap_warn:g}')
            if silent >= float(v['stale_timeout']):
                level = LEVEL_WARN
                notes.append(f'no telemetry for {silent:.1f} s' if self._ever_input
                             else f'no telemetry received yet ({silent:.1f} s)')
        level = self._measured_health(level, notes)
        if not notes:
            notes.append(f'estimating at {rate:.1f} Hz, {pipe.loops_closed} loop(s) closed')
        last = pipe.last_stamp_ns
        values = [
            ('samples_accepted', str(accepted)),
            ('samples_rejected', str(rejected_total)),
        ]
        values += [(f'rejected_{reason}', str(pipe.rejections.get(reason, 0)))
                   for reason in sorted(set(REJECTION_REASONS) | set(pipe.rejections))]
        values += [
            ('input_rate_hz', f'{rate:.3f}'),
            ('accepted_last_period', str(d_acc)),
            ('rejected_last_period', str(d_rej)),
            ('last_stamp_ns', 'n/a' if last is None else str(last)),
            ('last_stamp_s', 'n/a' if last is None else f'{last * 1e-9:.9f}'),
            ('seconds_since_telemetry', f'{silent:.3f}'),
            ('loops_closed', str(pipe.loops_closed)),
            ('last_theta_m', 'n/a' if loop is None else repr(loop.theta_m)),
            ('last_closure_gap', 'n/a' if loop is None else repr(loop.closure_gap)),
            ('pending_halves', str(pipe.pending_count)),
            ('busy_fraction', f'{(self._busy_ns - busy0) * 1e-9 / period:.3f}'),
            ('us_per_sample', f'{(self._busy_ns - busy0) * 1e-3 / max(d_acc, 1):.1f}'
             if d_acc else 'n/a'),
            ('pipeline_us_per_sample', f'{(self._pipeline_ns - pipe0) * 1e-3 / d_acc:.1f}'
             if d_acc else 'n/a'),
            ('resets', str(pipe.resets)),
            ('kernel', active_kernel(pipe.config.kernel)),
            # The per-state topics encoded and published (those with subscribers).
            ('state_topics_published', ' '.join(self._listened_state_topics) or 'none'),
            ('callback_errors', str(self._callback_errors)),
        ]
        values += self._measured_values()
        return encode_diagnostic_array(
            self.get_clock().now().nanoseconds, '',
            [(level, f'{self.get_name()}: estimator', '; '.join(notes),
              self.get_fully_qualified_name(), values)])

    def _measured_health(self, level: int, notes: list[str]) -> int:
        """WARN while the newest attitude residual or loop check is above its threshold, or
        when a residual was above it during the last period."""
        check = self.pipeline.measured
        warnings = check.residual_warnings - self._residual_warnings_mark
        self._residual_warnings_mark = check.residual_warnings
        residual = check.last_residual
        # (with a noise stated, a residual warns above its floor and k sigma both)
        also = f' and {check.warn_sigmas:g} sigma' if check.significance else ''
        if warnings or (residual is not None and check.residual_warns(residual)):
            level = max(level, LEVEL_WARN)
            notes.append(f'{warnings} attitude residual(s) above {check.attitude_residual_warn:g} '
                         f'rad{also} in the last period (newest '
                         f"{'n/a' if residual is None else f'{residual.angle:.3e}'} rad)")
        loop = check.last_check
        if loop is not None and check.loop_warns(loop):
            level = max(level, LEVEL_WARN)
            notes.append(f'loop {loop.index} phase residual {loop.phase_residual:+.3e} rad above '
                         f'{check.phase_residual_warn:g}{also}: the deformation model disagrees '
                         'with the measured attitude')
        return level

    def _measured_values(self) -> list[tuple[str, str]]:
        check = self.pipeline.measured
        residual = check.last_residual
        loop = check.last_check
        values = [
            ('measured_received', str(self._measured_in)),
            ('measured_accepted', str(check.accepted)),
            ('measured_rejected', str(sum(check.rejections.values()))),
        ]
        values += [(f'measured_rejected_{reason}', str(check.rejections.get(reason, 0)))
                   for reason in sorted(set(MEASUREMENT_REJECTION_REASONS)
                                        | set(check.rejections))]
        values += [
            ('measured_pending', str(check.pending_count)),
            ('attitude_residuals', str(check.evaluated)),
            ('last_attitude_residual', 'n/a' if residual is None else repr(residual.angle)),
            ('max_attitude_residual', repr(check.max_angle)),
            ('attitude_residuals_above_warn', str(check.residual_warnings)),
            ('loops_checked', str(check.loops_checked)),
            ('last_phase_residual', 'n/a' if loop is None else repr(loop.phase_residual)),
            ('phase_residuals_above_warn', str(check.phase_warnings)),
        ]
        if check.significance:      # (with a noise stated only)
            values += [
                ('last_attitude_residual_sigma', 'n/a' if residual is None or
                 residual.sigma is None else repr(residual.sigma)),
                ('max_attitude_residual_sigmas', repr(check.max_sigmas)),
                ('last_phase_residual_sigma', 'n/a' if loop is None or
                 loop.phase_residual_sigma is None else repr(loop.phase_residual_sigma)),
                ('max_phase_residual_sigmas', repr(check.max_phase_sigmas)),
                ('residual_warn_sigmas', repr(check.warn_sigmas)),
            ]
        return values

    # ----------------------------------------------------------------- recording
    def _open_recorder(self, path: str) -> None:
        from satphase.io.metadata import PARAMETERS_METADATA_NAME
        from satphase.io.writer import BagWriter

        writer = BagWriter(path)
        try:
            topics = [TOPIC_INERTIA, TOPIC_ATTITUDE, TOPIC_BODY_MOMENTUM,
                      TOPIC_ANGULAR_VELOCITY, TOPIC_LOOP_PHASE, TOPIC_EVENTS,
                      TOPIC_MEASURED_ATTITUDE, TOPIC_ATTITUDE_RESIDUAL, TOPIC_LOOP_CHECK,
                      TOPIC_IMU]
            if self.pipeline.expect_internal_momentum:
                topics.insert(1, TOPIC_INTERNAL_MOMENTUM)
            for topic in topics:
                writer.add_topic(topic, TOPIC_TYPES[topic])
            writer.add_metadata(PARAMETERS_METADATA_NAME,
                                recorded_parameters(self.pipeline.parameters))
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
                if self._pipeline is not None:
                    self._publish(self._pipeline.finish())
            except Exception as err:  # noqa: BLE001
                self._log('error', f'flushing the last outputs failed: {err}')
            try:
                self._recorder.close()
            except Exception as err:  # noqa: BLE001
                self._log('error', f'closing the recording failed: {err}')
            self._recorder = None

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def _known(changes: dict[str, Any]) -> dict[str, Any]:
    """The predictor's own parameters among ``changes`` (rclpy's built-ins are not ours)."""
    out = {}
    for name, value in changes.items():
        try:
            layer = predictor_spec(name).layer
        except KeyError:
            continue
        if layer in ('estimator', 'pipeline', 'node'):
            out[name] = value
    return out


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
            # no reference cycles): _collect_garbage.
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
