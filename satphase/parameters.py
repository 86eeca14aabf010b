"""Parameter names shared by the live node, the replay and the bag metadata.

The estimator's own parameters are the fields of
:class:`satphase.core.config.EstimatorConfig`. The names here are the *other* parameters
that may legitimately appear next to them (in a ROS 2 parameter file, in ``-p`` overrides or
in the parameters stored in a bag): the offline replay tolerates them, so one parameter file
serves both the node and ``satphase replay``. Standard library only.
"""

from __future__ import annotations

#: Name of the node whose ``ros__parameters`` section a parameter file is read from.
NODE_NAME = 'attitude_predictor'

#: Parameters that the replay itself uses (besides the estimator's).
#: ``inertial_frame_id``: frame_id of ``/satphase/attitude`` (the inertial frame).
REPLAY_PARAMETER_NAMES: frozenset[str] = frozenset({
    'inertial_frame_id',
})

#: Parameters of the live node only (QoS, topics, recording, timing). The replay ignores them.
NODE_PARAMETER_NAMES: frozenset[str] = frozenset({
    'use_sim_time',
    'qos_depth',
    'qos_reliability',
    'qos_durability',
    'record_path',
    'record',
    'record_compression',
    'record_chunk_size',
    'record_flush_interval',
    'record_max_bytes',
    'record_max_duration',
    'overwrite',
    'pairing_timeout',
    'pairing_max_pending',
    'max_pending',
    'diagnostics_period',
    'publish_diagnostics',
    'publish_tf',
    'body_frame_id',
    'inertia_topic',
    'internal_momentum_topic',
    'attitude_topic',
    'body_momentum_topic',
    'angular_velocity_topic',
    'loop_phase_topic',
    'start_type_description_service',
    'use_internal_momentum',     # the replay honours it too: false = L_o = 0
    'stale_timeout',
    'closure_gap_warn',          # the replay honours it too (loop status WARN level)
    'reset_on_time_jump',        # the replay honours it too
})

#: Keys the simulator stores next to the estimator parameters in a bag.
SIMULATION_PARAMETER_NAMES: frozenset[str] = frozenset({
    'scenario',
    'rate',
    'duration',
})

#: Every non-estimator name the replay accepts without complaint.
TOLERATED_PARAMETER_NAMES: frozenset[str] = (
    REPLAY_PARAMETER_NAMES | NODE_PARAMETER_NAMES | SIMULATION_PARAMETER_NAMES)

#: Metadata record name under which a bag stores its parameters (``{'yaml': <text>}``).
PARAMETERS_METADATA_NAME = 'satphase.parameters'
