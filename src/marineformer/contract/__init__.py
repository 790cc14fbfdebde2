"""The message contract over standard ROS 2 Jazzy messages (docs/spec.md, topics), pure Python.

The core owns it so that bag evaluation needs no ROS package; the ``marine_msgs_py`` ament
package re-exports these modules under its own name for the nodes.

* :mod:`.topics` - topic names, frames and message type names.
* :mod:`.codecs` - numpy codecs between the messages and the core's arrays; duck-typed, so they
  decode rclpy messages, rosbags-deserialised messages and mcap-ros2-support messages alike
  (encoding imports the message classes, which only a ROS node does).
* :mod:`.observation` - rebuilds the core's observation dict from the decoded messages of one
  control step; its sensor layout comes from :class:`marineformer.config.EnvConfig`.
* :mod:`.errors` - :class:`CodecError`.
"""

from marineformer.contract.errors import CodecError

__all__ = ["CodecError"]
