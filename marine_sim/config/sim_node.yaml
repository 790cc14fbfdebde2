# ros2 run marine_sim sim_node --ros-args --params-file install/marine_sim/share/marine_sim/config/sim_node.yaml
/**/sim_node:
  ros__parameters:
    test_set: test-2        # test-1, test-2, val-1, val-2, density-*
    seed: -1                # -1: the set's fixed episodes; >= 0: training scenes of that seed
    episode_start: 0
    episode_count: 5        # 0 = all
    rate: 4.0               # Hz when free-running
    lock_step: true         # step when the policy's command for the last step has arrived
    step_timeout: 1.0       # s
    wait_for_subscribers: 0
    marker_period: 4        # steps (0 = no markers)
    shutdown_when_done: false
