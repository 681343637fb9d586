"""Start inference_node and mapper_node with the TUM topic names (needs a full ROS 2 install:
launch and launch_ros are not on PyPI).

    ros2 launch g3t_ros g3t.launch.py [params_file:=my.yaml] [use_sim_time:=true]
        [image:=/camera/rgb/image_color] [depth:=/camera/depth/image]
        [camera_info:=/camera/rgb/camera_info] [imu:=/imu]

then e.g. ``ros2 bag play <tum bag> --clock`` and watch /g3t/map in RViz (fixed frame ``map``).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

TOPICS = {
    "image": "/camera/rgb/image_color",
    "depth": "/camera/depth/image",
    "camera_info": "/camera/rgb/camera_info",
    "imu": "/imu",
}


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("g3t_ros"), "config", "g3t.yaml")
    params_file = LaunchConfiguration("params_file")
    use_sim_time = LaunchConfiguration("use_sim_time")
    arguments = [
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="YAML with inference_node and mapper_node ros__parameters"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="follow /clock (bag replay)"),
    ]
    arguments += [DeclareLaunchArgument(name, default_value=topic, description=f"input topic `{name}`")
                  for name, topic in TOPICS.items()]
    common = [params_file, {"use_sim_time": use_sim_time}]
    inference = Node(package="g3t_ros", executable="inference_node", name="inference_node", output="screen",
                     parameters=common,
                     remappings=[(name, LaunchConfiguration(name)) for name in TOPICS])
    mapper = Node(package="g3t_ros", executable="mapper_node", name="mapper_node", output="screen",
                  parameters=common)
    return LaunchDescription(arguments + [inference, mapper])
