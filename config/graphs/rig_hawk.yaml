# The 1-DOF Hawk rig: emulator on a pseudo-terminal and the DAQ/servo driver.
# For the real rig, drop the emulator node and set daq_node's port to the rig's device.
graph:
  name: rig_hawk
  namespace: psr
  variables: {time_scale: '1'}
  nodes:
    - name: rig_emulator
      executable: rig_emulator
      ros_args: false
      arguments: ['${config}/rigs/hawk_1dof.yaml', --port, '${run}/rig', --time-scale, '${time_scale}']
    - name: daq_node
      executable: daq_node
      parameters: ['${config}/params/daq_node.yaml']
      overrides:
        port: '${run}/rig'
        rig_config: '${config}/rigs/hawk_1dof.yaml'
      restart: on-failure
