# ros2 run marine_nav recorder_node --ros-args --params-file install/marine_nav/share/marine_nav/config/recorder_node.yaml
/**/recorder_node:
  ros__parameters:
    output: ""              # bag directory to create; "" = bags/rec-<time>
    lock_step: false
    diagnostics: true       # also record /diagnostics
    markers: true           # also record <ns>/markers
    maps: true              # also record the policy node's maps (<ns>/current_map, static_map, forecasts)
    flush_period: 0.5       # s: at most this much is lost if the recorder is killed
