# The 2-DOF M2370 pendulum support rig at 1 kHz: emulator, driver, recorder and fit service.
# Run `psr rig impulse --amplitude 10` against it, then `psr identify` the bag (or call
# /psr/fit/derivatives). Variables: time_scale, bag.
graph:
  name: rig_m2370
  namespace: psr
  variables: {time_scale: '1', bag: '${log}/impulse_bag'}
  nodes:
    - name: rig_emulator
      executable: rig_emulator
      ros_args: false
      arguments: ['${config}/rigs/m2370_2dof.yaml', --port, '${run}/rig',
                  --time-scale, '${time_scale}', --seed, '11']
    - name: daq_node
      executable: daq_node
      parameters: ['${config}/params/daq_node.yaml']
      overrides:
        port: '${run}/rig'
        rig_config: '${config}/rigs/m2370_2dof.yaml'
    - name: recorder_node
      executable: recorder_node
      overrides:
        output: '${bag}'
        topics: [/psr/rig/sample, /psr/tailplane/command, /diagnostics]
    - name: fit_node
      executable: fit_node
      overrides:
        rig_config: '${config}/rigs/m2370_2dof.yaml'
        report_dir: '${log}/fits'
