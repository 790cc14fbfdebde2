"""ament_python package: the MarineFormer simulator node."""

from glob import glob

from setuptools import find_packages, setup

package_name = "marine_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools", "numpy"],
    zip_safe=True,
    maintainer="MarineFormer maintainers",
    maintainer_email="marineformer@example.com",
    description="MarineFormer simulator node publishing the docs/spec.md §9 topics",
    license="MIT",
    entry_points={"console_scripts": [f"sim_node = {package_name}.sim_node:main"]},
)
