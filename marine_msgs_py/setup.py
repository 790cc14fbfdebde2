"""ament_python package: the MarineFormer message contract (no generated interfaces)."""

import importlib.util
from pathlib import Path

from setuptools import find_packages, setup

package_name = "marine_msgs_py"


def _ros_python_prefix() -> Path | None:
    """The prefix whose ament index lists rclpy, found from rclpy's location (None if absent)."""
    spec = importlib.util.find_spec("rclpy")
    if spec is None or spec.origin is None:
        return None
    for parent in Path(spec.origin).parents:
        if (parent / "share" / "ament_index" / "resource_index" / "packages" / "rclpy").is_file():
            return parent
    return None


def _python_prefix_hook() -> str:
    """Write the environment hook that puts rclpy's prefix on AMENT_PREFIX_PATH.

    With the PyPI ``ros-jazzy-*`` wheels, rclpy and the message packages live in a
    virtual environment whose ``share/ament_index`` must be on ``AMENT_PREFIX_PATH``
    for ament_index lookups; ``install/setup.bash`` does not know about it otherwise.
    The prefix is the one holding the rclpy this build imports (the venv, or
    ``/opt/ros/jazzy`` for a system install, where the hook changes nothing).
    Listed as a colcon hook in the repository's ``colcon.meta``.
    """
    hook = Path("build") / "hook" / "ros_python_prefix.dsv"
    hook.parent.mkdir(parents=True, exist_ok=True)
    prefix = _ros_python_prefix()
    line = f"prepend-non-duplicate;AMENT_PREFIX_PATH;{prefix}\n" if prefix is not None else ""
    if not hook.exists() or hook.read_text() != line:
        hook.write_text(line)
    return str(hook)


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/hook", [_python_prefix_hook()]),
    ],
    install_requires=["setuptools", "numpy"],
    zip_safe=True,
    maintainer="MarineFormer maintainers",
    maintainer_email="marineformer@example.com",
    description="MarineFormer topic names, QoS, frames and numpy codecs for standard ROS 2 messages",
    license="MIT",
    entry_points={"console_scripts": []},
)
