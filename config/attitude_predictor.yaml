# Default parameters of the attitude predictor node (satphase.nodes.attitude_predictor).
#   attitude_predictor --ros-args --params-file config/attitude_predictor.yaml
# The same file serves `satphase replay` (it ignores the node-only entries).
attitude_predictor:
  ros__parameters:
    # --- estimator (satphase.core.config.EstimatorConfig); changes apply at the next ~/reset
    initial_attitude: [0.0, 0.0, 0.0, 1.0]     # [x, y, z, w], body reference frame -> inertial
    initial_angular_velocity: [0.0, 0.0, 1.0]  # rad/s, body frame, at the first sample
    angular_momentum: []                       # kg m^2/s, inertial; exactly one of the two, [] = unset
    integrator: auto                           # 'auto', 'dop853' (order 8) or 'dopri5' (order 5)
    kernel: auto                               # 'auto', 'compiled' (C extension) or 'python' (reference)
    integration_tolerance: 1.0e-12             # rad, local error bound per substep
    max_substeps: 5000                         # per telemetry interval (a guard)
    interpolation_order: 8                     # samples per interpolation stencil
    interpolation_lookahead: 0                 # future samples used (0 = causal)
    triangle_tolerance: 1.0e-9                 # relative slack in I1 + I2 >= I3
    loop_closure_fraction: 0.25                # gap / largest excursion that closes a loop
    open_arc_periods: 1.5                      # orbit periods without a return -> open arc
    internal_momentum_zero: 0.0                # kg m^2/s: |L_o| at or below counts as zero
    inertia_noise: 0.0                         # kg m^2, 1-sigma per inertia entry (any noise > 0: /satphase/imu)
    internal_momentum_noise: 0.0               # kg m^2/s, 1-sigma per L_o component
    initial_attitude_sigma: 0.0                # rad, 1-sigma per body axis of initial_attitude
    initial_angular_velocity_sigma: 0.0        # rad/s, 1-sigma per axis of initial_angular_velocity
    angular_momentum_sigma: 0.0                # kg m^2/s, 1-sigma per component of angular_momentum
    # --- node (read-only ones are fixed at start-up)
    inertial_frame_id: inertial                # read-only: frame_id of /satphase/attitude
    qos_depth: 5000                            # read-only: history depth (1 s at 5 kHz)
    qos_reliability: reliable                  # read-only: 'reliable' or 'best_effort'
    use_internal_momentum: true                # read-only: false = L_o = 0, inertia alone is a sample
    max_pending: 1000                          # read-only: stamps waiting for their partner half
    pairing_timeout: 1.0                       # s without a completed pair -> waiting halves dropped
    diagnostics_period: 1.0                    # s between /diagnostics messages
    stale_timeout: 2.0                         # s without telemetry -> /diagnostics WARN
    closure_gap_warn: 1.0e-3                   # rad: loop closure gap above this -> WARN
    reset_on_time_jump: false                  # true: a stamp jumping back resets the estimator
    attitude_residual_warn: 1.0e-3             # rad: measured-attitude residual above this -> WARN
    phase_residual_warn: 1.0e-3                # rad: |theta_measured - theta_m| above this -> WARN
    measured_attitude_noise: 0.0               # rad per axis, 1-sigma of the star tracker (0 = none stated)
    residual_warn_sigmas: 5.0                  # residuals WARN only beyond this many combined sigmas (and the floors)
    use_measured_attitude: true                # read-only: false = measured attitude not read (faster)
    measured_attitude_history: 5.0             # read-only: s of prediction kept for late measurements
    record_path: ''                            # read-only: MCAP file of inputs + outputs ('' = off)
