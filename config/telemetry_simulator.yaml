# Default parameters of the telemetry simulator node (satphase.nodes.telemetry_simulator).
#   telemetry_simulator --ros-args --params-file config/telemetry_simulator.yaml
telemetry_simulator:
  ros__parameters:
    scenario: antenna_axis3        # satphase.core.scenarios.SCENARIO_NAMES
    scenario_overrides: ''         # quoted YAML mapping of scenario settings, e.g. '{deploy_center: 30.0}'
    rate: 100.0                    # Hz
    duration: 0.0                  # s of scenario time (0 = the scenario's default: 2 loops or more)
    speed: 1.0                     # 1 = real time, N = N x faster, 0 = as fast as possible
    start_stamp_ns: 0              # ns since the epoch of the first stamp (0 = clock at start)
    frame_id: body                 # telemetry frame_id
    inertial_frame_id: inertial    # truth attitude frame_id
    publish_truth: true            # /satphase/truth/attitude where the scenario has truth
    use_internal_momentum: true    # publish /satphase/internal_momentum
    qos_depth: 1000
    qos_reliability: reliable
    wait_for_subscribers: 10.0     # s to wait for min_subscribers (0 = do not wait)
    min_subscribers: 1             # subscribers per telemetry topic before publishing (2: predictor + recorder)
    linger: 1.0                    # s to stay up after the last sample
    measured_attitude_rate: 0.0    # Hz of /satphase/measured_attitude from the truth (0 = none)
    measured_attitude_noise: 1.0e-5  # rad per axis (1-sigma), body-frame rotation vector
    measured_attitude_bias: [0.0, 0.0, 0.0]  # rad, constant body-frame rotation vector
    measured_attitude_seed: 1      # seed of the noise
    anomaly_stop_time: -1.0        # s: measured attitude of a body whose deformation stops here (< 0 = none)
