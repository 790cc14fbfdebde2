# ros2 run marine_sim sim_node --ros-args --params-file install/marine_sim/share/marine_sim/config/sim_node.yaml
# The defaults, as a first run: wait for a policy (ros2 run marine_nav policy_node), run every episode of
# the set free-running at 4 Hz, then say so and exit. lock_step: true here and in policy_node.yaml together.
/**/sim_node:
  ros__parameters:
    test_set: test-2        # test-1, test-2, val-1, val-2, density-*
    seed: -1                # -1: the set's fixed episodes; >= 0: training scenes of that seed
    episode_start: 0
    episode_count: 0        # 0 = all of the set
    rate: 4.0               # Hz when free-running
    lock_step: false        # true: step when the policy's command for the last step has arrived
    step_timeout: 1.0       # s (lock-step: per step; free-running: the first step's wait)
    cmd_timeout: 2.0        # s without any command before the simulator brings the boat to rest (warns once)
    wait_for_subscribers: 1 # sensor subscribers (a policy) to wait for before the first step
    marker_period: 4        # steps (0 = no markers)
    shutdown_when_done: true
    publish_clock: true     # one simulator per ROS domain publishes /clock (a second boat's: false)
    autostart: true         # configure and activate at start-up (false: wait unconfigured for a lifecycle manager)
