# ros2 run marine_nav policy_node --ros-args --params-file install/marine_nav/share/marine_nav/config/policy_node.yaml
# (the source tree's marine_nav/config/policy_node.yaml works as well). "/**/policy_node" matches the node in
# any namespace (/usv by default, or -r __ns:=/boat2).
/**/policy_node:
  ros__parameters:
    model: default          # '' / default: the default shipped policy; a checkpoint directory; or apf, orca, mpc, mf-dagger, ...
    shield: ""              # "" or mpc
    test_set: test-2        # env config when the model brings none
    lock_step: false        # true with a lock-step simulator (reliable sensor QoS)
    control_rate: 4.0       # Hz (dt = 0.25 s)
    stale_periods: 2.0      # control periods without input before the safe command
    diagnostics_period: 1.0 # s
    threads: 1              # torch threads
    traced: true            # a learned model acts with its traced forward (false: eager)
    precision: float32      # float64: eager, the same episodes on every CPU
    mpc_params: ""          # MPCParams overrides for mpc / shield mpc, e.g. flow_model=map,static_model=map,forecast=learned
    publish_maps: true      # current_map, static_map, forecasts (MarkerArrays in map); false: none (maps kept for diagnostics)
    map_rate: 2.0           # Hz of the map markers (between steps)
    pose_jump: 1.0          # m per step off the odometry's own prediction: a pose jump (counted, maps reset)
    autostart: true         # configure and activate at start-up (false: wait unconfigured for a lifecycle manager)
