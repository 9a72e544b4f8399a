# DAQ/servo driver defaults (see README, "daq_node"). Units: s, Hz.
/**:
  ros__parameters:
    baudrate: 921600
    frame_id: psr_rig
    watchdog_timeout: 0.5        # rig s without a tailplane command -> safe deflection
    heartbeat_period: 0.25       # wall s
    reconnect_min: 0.2           # wall s, first retry delay (doubles up to reconnect_max)
    reconnect_max: 5.0
    stale_timeout: 0.5           # wall s without samples -> reopen the port
    publish_joint_states: true
    joint_states_max_rate: 100.0
    publish_clock: false
    diagnostics_period: 1.0
