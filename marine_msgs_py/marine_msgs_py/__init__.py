"""MarineFormer message contract over standard ROS 2 Jazzy messages (docs/spec.md §9).

* :mod:`marine_msgs_py.topics` - topic names, frames and message type names.
* :mod:`marine_msgs_py.qos` - the QoS profile of every topic (needs rclpy).
* :mod:`marine_msgs_py.codecs` - numpy codecs between the messages and the core's
  arrays; pure numpy and duck-typed, so they decode rclpy messages, rosbags-
  deserialised messages and mcap-ros2-support messages alike, without rclpy.
* :mod:`marine_msgs_py.observation` - rebuilds the core's observation dict from the
  decoded messages of one control step.
"""

from marineformer.contract.errors import CodecError

__all__ = ["CodecError"]
__version__ = "0.1.0"
