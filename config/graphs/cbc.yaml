# Control-based continuation: the rig (emulated here; `psr cbc run --port` drops the emulator
# and points daq_node at the real rig), its driver, the CBC node and a recorder. `psr cbc run`
# starts it and runs the cbc/run action. Variables: rig (rig YAML with a cbc: section),
# time_scale (emulated rig s per wall s), port (the rig's port), bag (output bag directory).
graph:
  name: cbc
  namespace: psr
  variables: {rig: '${config}/rigs/hawk_1dof.yaml', time_scale: '1', port: '${run}/rig',
              bag: '${log}/cbc_bag'}
  shutdown_timeout: 10.0
  nodes:
    - name: rig_emulator
      executable: rig_emulator
      ros_args: false
      arguments: ['${rig}', --port, '${port}', --time-scale, '${time_scale}', --seed, '7']
    - name: daq_node
      executable: daq_node
      parameters: ['${config}/params/daq_node.yaml']
      overrides:
        port: '${port}'
        rig_config: '${rig}'
        joint_states_max_rate: 50.0
        # Room for a scheduling hiccup of a faster-than-real-time graph on a small machine
        # (the real rig uses the 0.5 s default; cbc_node commands on every sample).
        watchdog_timeout: 2.0
    - name: recorder_node
      executable: recorder_node
      overrides:
        output: '${bag}'
        topics: [/psr/rig/sample, /psr/tailplane/command, /psr/cbc/points, /diagnostics]
    - name: cbc_node
      executable: cbc_node
      overrides:
        rig_config: '${rig}'
        link_timeout: 3.0
