"""Start inference_node and mapper_node with the TUM topic names (needs a full ROS 2 install:
launch and launch_ros are not on PyPI, so this file is checked by reading only).

    ros2 launch g3t_ros g3t.launch.py [namespace:=robot1] [frame_prefix:=robot1/]
        [params_file:=my.yaml] [use_sim_time:=true]
        [image:=camera/rgb/image_color] [depth:=camera/depth/image]
        [camera_info:=camera/rgb/camera_info] [imu:=imu]

Topic names are relative: with ``namespace:=robot1`` both nodes, their inputs (default TUM
names) and outputs move under ``/robot1`` (as ``PushRosNamespace`` in an including launch file
does); the shipped config's ``/**/<node>`` sections apply in any namespace.  Then e.g.
``ros2 bag play <tum bag> --clock`` (into the same namespace) and watch ``g3t/map`` in RViz
(fixed frame ``<frame_prefix>map``).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

TOPICS = {
    "image": "camera/rgb/image_color",
    "depth": "camera/depth/image",
    "camera_info": "camera/rgb/camera_info",
    "imu": "imu",
}


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("g3t_ros"), "config", "g3t.yaml")
    namespace = LaunchConfiguration("namespace")
    arguments = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of both nodes and their topics"),
        DeclareLaunchArgument("frame_prefix", default_value="",
                              description="prefix of the frames the nodes publish, e.g. robot1/"),
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="YAML with inference_node and mapper_node ros__parameters"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="follow /clock (bag replay)"),
    ]
    arguments += [DeclareLaunchArgument(name, default_value=topic, description=f"input topic `{name}`")
                  for name, topic in TOPICS.items()]
    common = [LaunchConfiguration("params_file"), {"use_sim_time": LaunchConfiguration("use_sim_time"),
                                                   "frame_prefix": LaunchConfiguration("frame_prefix")}]
    inference = Node(package="g3t_ros", executable="inference_node", name="inference_node", namespace=namespace,
                     output="screen", parameters=common,
                     remappings=[(name, LaunchConfiguration(name)) for name in TOPICS])
    mapper = Node(package="g3t_ros", executable="mapper_node", name="mapper_node", namespace=namespace,
                  output="screen", parameters=common)
    return LaunchDescription(arguments + [inference, mapper])
