"""Calibration: the camera driver and calibration_service.

    ros2 launch stereofas_ros calibration.launch.py                 # synthetic board scene
    ros2 launch stereofas_ros calibration.launch.py source:=opencv rgb_device:=0 ir_device:=2 \\
        board:=circles board_cols:=7 board_rows:=6 board_spacing_m:=0.03
    ros2 service call /camera/calibration/capture std_srvs/srv/Trigger     # once per view
    ros2 service call /camera/calibration/calibrate std_srvs/srv/Trigger

With the synthetic source the driver shows the board scene (synthetic.scene: board), its board
the one calibration_service looks for. Parameters: config/camera_driver.yaml and
calibration_service.yaml, then ``params_file``, then the arguments given here; an argument left
empty keeps the YAMLs' value.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import (
    DeclareLaunchArgument,
    OpaqueFunction,
    SetEnvironmentVariable,
)
from launch.launch_description import LaunchDescription
from launch_ros.actions import Node

from stereofas_ros.ros.launch_args import number, required

PACKAGE = 'stereofas_ros'
ARGUMENTS = (  # name, default, description
    ('source', '', 'frame source: synthetic (the board scene) or opencv (two UVC/V4L2'
     ' devices); empty: the YAML value (synthetic)'),
    ('rgb_device', '', 'source opencv: colour device index or path; empty: the YAML value (0)'),
    ('ir_device', '', 'source opencv: IR device index or path; empty: the YAML value (1)'),
    ('fps', '10.0', 'capture rate (Hz; 10 is plenty for calibration); empty: the YAML value'
     ' (30.0)'),
    ('board', '', "board type: circles (the paper's ring board), acircles, chessboard or"
     ' charuco; empty: the YAML value (circles)'),
    ('board_cols', '', 'OpenCV pattern columns; empty: the YAML value (7)'),
    ('board_rows', '', 'OpenCV pattern rows; empty: the YAML value (6)'),
    ('board_spacing_m', '', 'circle / square spacing (m); empty: the YAML value (0.03)'),
    ('min_views', '', 'views a calibration needs; empty: the YAML value (10)'),
    ('output_dir', '', 'where calibrations are written; empty: the YAML value'
     ' ($ROS_HOME/stereofas_calibration)'),
    ('params_file', '', 'a YAML file of node parameters (/**: ros__parameters: form), applied'
     ' after the shipped config/*.yaml and before these arguments'),
    ('namespace', 'camera', 'namespace of the nodes and topics'),
)


def _nodes(context):
    arg = {name: context.launch_configurations.get(name, '').strip() for name, _, _ in ARGUMENTS}
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    extra = []
    if arg['params_file']:
        extra = [os.path.abspath(os.path.expanduser(arg['params_file']))]
        if not os.path.isfile(extra[0]):
            raise ValueError(f'params_file: expected a YAML file, got {arg["params_file"]!r}')
    driver = {'synthetic.scene': 'board'}
    service = {}
    for name, key in (('source', 'source'), ('rgb_device', 'opencv.rgb_device'),
                      ('ir_device', 'opencv.ir_device')):
        if arg[name]:
            driver[key] = arg[name]
    if arg['fps']:
        driver['fps'] = number('fps', arg['fps'])
    if arg['board']:
        driver['synthetic.board'] = service['board'] = arg['board']
    for name, kind in (('board_cols', int), ('board_rows', int), ('board_spacing_m', float)):
        if arg[name]:
            driver[f'synthetic.{name}'] = service[name] = number(name, arg[name], kind)
    if arg['min_views']:
        service['min_views'] = number('min_views', arg['min_views'], int)
    if arg['output_dir']:
        service['output_dir'] = os.path.abspath(os.path.expanduser(arg['output_dir']))
    common = {'package': PACKAGE, 'namespace': arg['namespace'], 'output': 'screen'}
    return [
        Node(executable='camera_driver', name='camera_driver', on_exit=required('camera_driver'),
             **common,
             parameters=[os.path.join(config, 'camera_driver.yaml'), *extra, driver]),
        Node(executable='calibration_service', name='calibration_service',
             on_exit=required('calibration_service'), **common,
             parameters=[os.path.join(config, 'calibration_service.yaml'), *extra, service]),
    ]


def generate_launch_description():
    actions = [DeclareLaunchArgument(name, default_value=default, description=description)
               for name, default, description in ARGUMENTS]
    if not os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        # The shared-memory segment large images need (see config/fastdds_shm.xml).
        profile = os.path.join(get_package_share_directory(PACKAGE), 'config', 'fastdds_shm.xml')
        actions.append(SetEnvironmentVariable('FASTDDS_DEFAULT_PROFILES_FILE', profile))
    actions.append(OpaqueFunction(function=_nodes))
    return LaunchDescription(actions)
