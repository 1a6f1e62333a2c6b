"""The demo: acquisition.launch.py with composed:=false (the four separate nodes).

    ros2 launch stereofas_ros demo.launch.py subject_id:=s-001 attack_type:=live record:=true

Every argument of acquisition.launch.py applies (ros2 launch stereofas_ros demo.launch.py
--show-args lists them).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import IncludeLaunchDescription
from launch.launch_description import LaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource


def generate_launch_description():
    acquisition = os.path.join(get_package_share_directory('stereofas_ros'), 'launch',
                               'acquisition.launch.py')
    return LaunchDescription([IncludeLaunchDescription(PythonLaunchDescriptionSource(acquisition),
                                                       launch_arguments=[('composed', 'false')])])
