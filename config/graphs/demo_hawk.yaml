# The demo: the 1-DOF Hawk rig emulated faster than real time, its driver, the sweep manager,
# the model estimator and a recorder. `psr demo` starts it, runs a round-trip sweep, then
# analyses the bag. Variables: time_scale (rig s per wall s), bag (output bag directory).
graph:
  name: demo_hawk
  namespace: psr
  variables: {time_scale: '8', bag: '${log}/sweep_bag'}
  shutdown_timeout: 10.0
  nodes:
    - name: rig_emulator
      executable: rig_emulator
      ros_args: false
      arguments: ['${config}/rigs/hawk_1dof.yaml', --port, '${run}/rig',
                  --time-scale, '${time_scale}', --seed, '7']
    - name: daq_node
      executable: daq_node
      parameters: ['${config}/params/daq_node.yaml']
      overrides:
        port: '${run}/rig'
        rig_config: '${config}/rigs/hawk_1dof.yaml'
        joint_states_max_rate: 50.0
        # The faster-than-real-time graph keeps both cores busy: give the command watchdog
        # room for a scheduling hiccup (the real rig uses the 0.5 s default).
        watchdog_timeout: 2.0
    - name: recorder_node
      executable: recorder_node
      overrides:
        output: '${bag}'
        # Not the 1 kHz-class estimator output: at this time scale two such streams would
        # overload a 2-core machine (the model is validated offline from the samples instead).
        topics: [/psr/rig/sample, /psr/tailplane/command, /psr/sweep/status, /psr/sweep/points,
                 /diagnostics]
    - name: sweep_node
      executable: sweep_node
      overrides:
        rig_config: '${config}/rigs/hawk_1dof.yaml'
        table: '${config}/models/hawk_table1.yaml'
        link_timeout: 3.0
    - name: estimator_node
      executable: estimator_node
      required: false
      overrides:
        rig_config: '${config}/rigs/hawk_1dof.yaml'
        table: '${config}/models/hawk_table1.yaml'
