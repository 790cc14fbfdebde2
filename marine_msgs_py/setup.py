"""ament_python package: the MarineFormer message contract (no generated interfaces)."""

import sys
from pathlib import Path

from setuptools import find_packages, setup

package_name = "marine_msgs_py"
here = Path(__file__).resolve().parent


def _python_prefix_hook() -> str:
    """Write the environment hook that puts this Python's prefix on AMENT_PREFIX_PATH.

    With the PyPI ``ros-jazzy-*`` wheels, rclpy and the message packages live in a
    virtual environment whose ``share/ament_index`` must be on ``AMENT_PREFIX_PATH``
    for ament_index lookups. The Python that builds this package is the one whose
    site-packages hold rclpy, so its ``sys.prefix`` is recorded. Against a system
    install (``/opt/ros/jazzy``) the prefix has no ament index and the hook is empty.
    Listed as a colcon hook in the repository's ``colcon.meta``.
    """
    hook = here / "build" / "hook" / "ros_python_prefix.dsv"
    hook.parent.mkdir(parents=True, exist_ok=True)
    prefix = Path(sys.prefix)
    print("HOOKDEBUG", sys.prefix, sys.executable, file=sys.stderr)
    line = ""
    if (prefix / "share" / "ament_index" / "resource_index" / "packages").is_dir():
        line = f"prepend-non-duplicate;AMENT_PREFIX_PATH;{prefix}\n"
    if not hook.exists() or hook.read_text() != line:
        hook.write_text(line)
    return str(hook.relative_to(here))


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
