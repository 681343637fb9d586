"""ament_python build of g3t_ros (colcon) and a plain pip-installable package."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "g3t_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    package_data={PACKAGE: ["ros/fastdds.xml"]},  # the default Fast DDS profile (g3t_ros.ros.dds_profile)
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + [f"{PACKAGE}/ros/fastdds.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="g3t_ros developers",
    description="Gravity-aligned 3-D mapping from camera streams (G3T / G3T-Long) for ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"inference_node = {PACKAGE}.ros.inference_node:main",
            f"mapper_node = {PACKAGE}.ros.mapper_node:main",
            f"g3t = {PACKAGE}.cli:main",
        ],
    },
)
