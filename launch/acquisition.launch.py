"""Live acquisition: camera source -> speckle depth -> D2C -> session recorder.

    ros2 launch stereofas_ros acquisition.launch.py                    # one process
    ros2 launch stereofas_ros acquisition.launch.py composed:=false    # four nodes
    ros2 launch stereofas_ros acquisition.launch.py record:=true subject_id:=s-001 \\
        material:=print attack_type:=print pai_id:=print-01 output_dir:=~/sessions
    ros2 launch stereofas_ros acquisition.launch.py --show-args

composed:=true runs the ``acquisition`` executable (node /<namespace>/acquisition), composed:=false
the separate nodes camera_driver, speckle_depth, d2c_aligner and session_recorder. Both read the
same parameter names: config/camera_driver.yaml, speckle_depth.yaml, d2c_aligner.yaml and
session_recorder.yaml (the shipped defaults), then ``params_file``, then the arguments given
here. An argument left empty keeps the YAMLs' value. With record:=false the recorder waits for
``ros2 service call /camera/recorder/start std_srvs/srv/Trigger``.
"""

import os

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from launch.actions import (
    DeclareLaunchArgument,
    OpaqueFunction,
    SetEnvironmentVariable,
)
from launch.launch_description import LaunchDescription
from launch_ros.actions import Node

from stereofas_ros.ros.launch_args import flag, number, required, yaml_params

PACKAGE = 'stereofas_ros'
NODES = ('camera_driver', 'speckle_depth', 'd2c_aligner', 'session_recorder')
METADATA = ('subject_id', 'pai_id', 'lighting', 'operator', 'notes')
ARGUMENTS = (  # name, default, description
    ('composed', 'true', 'true: one process (the acquisition executable); false: the separate'
     ' nodes camera_driver, speckle_depth, d2c_aligner, session_recorder'),
    ('source', '', 'frame source: synthetic (no hardware), opencv (UVC/V4L2 devices or files)'
     ' or orbbec (an Orbbec module or recording); empty: the YAML value (synthetic)'),
    ('playback_file', '', 'source orbbec: an Orbbec SDK recording (.bag) to play; empty: the'
     ' YAML value (none: a live device)'),
    ('depth_source', '', "software (the speckle matcher) or device (source orbbec: the"
     " module's own depth; the separate graph then runs no speckle_depth); empty: the YAML"
     ' value (software)'),
    ('material', '', 'synthetic source: live, print, replay, silicone_mask or resin_mask;'
     ' empty: the YAML value (live)'),
    ('distance', '', 'subject distance (m): the synthetic scene distance and the session'
     ' distance_m; empty: the YAML value (synthetic 0.5, recorded as such; opencv: unknown)'),
    ('fps', '', 'capture rate (Hz); empty: the YAML value (30.0)'),
    ('rgb_device', '', 'source opencv: colour device index or path; empty: the YAML value (0)'),
    ('ir_device', '', 'source opencv: IR device index or path; empty: the YAML value (1)'),
    ('subject_id', '', 'session metadata: subject identifier (letters, digits, . _ -);'
     ' empty: the YAML value (anonymous)'),
    ('attack_type', '', 'session metadata: live, print, replay, paper_mask, silicone_mask or'
     ' resin_mask; empty: the material for the synthetic source, else the YAML value (live)'),
    ('pai_id', '', 'session metadata: presentation attack instrument id'),
    ('lighting', '', 'session metadata: lighting conditions'),
    ('operator', '', 'session metadata: who records the session'),
    ('notes', '', 'session metadata: free text'),
    ('record', 'false', 'true: the recorder starts a session at launch; false: it waits for'
     ' its recorder/start service'),
    ('output_dir', '', 'folder that receives one folder per session; empty: the YAML value'
     ' (sessions, relative to the current directory)'),
    ('params_file', '', 'a YAML file of node parameters (/**: ros__parameters: form), applied'
     ' after the shipped config/*.yaml and before these arguments'),
    ('namespace', 'camera', 'namespace of the nodes and topics'),
)


def _nodes(context):
    arg = {name: context.launch_configurations.get(name, '').strip() for name, _, _ in ARGUMENTS}
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    files = {n: os.path.join(config, f'{n}.yaml') for n in NODES}
    extra = []
    if arg['params_file']:
        extra = [os.path.abspath(os.path.expanduser(arg['params_file']))]
        if not os.path.isfile(extra[0]):
            raise ValueError(f'params_file: expected a YAML file, got {arg["params_file"]!r}')
    yaml_values = yaml_params(list(files.values()) + extra)
    driver, recorder = {}, {'autostart': flag('record', arg['record'])}
    for name, key in (('source', 'source'), ('material', 'synthetic.material'),
                      ('rgb_device', 'opencv.rgb_device'), ('ir_device', 'opencv.ir_device'),
                      ('playback_file', 'orbbec.playback_file'),
                      ('depth_source', 'depth.source')):
        if arg[name]:
            driver[key] = arg[name]
    if arg['fps']:
        driver['fps'] = number('fps', arg['fps'])
    synthetic = driver.get('source', yaml_values.get('source', 'synthetic')) == 'synthetic'
    if arg['distance']:
        driver['synthetic.distance_m'] = recorder['distance_m'] = number('distance',
                                                                          arg['distance'])
    elif synthetic:
        recorder['distance_m'] = float(yaml_values.get('synthetic.distance_m', 0.5))
    for name in METADATA:
        if arg[name]:
            recorder[name] = arg[name]  # a string, even for subject_id:=01
    if arg['attack_type']:
        recorder['attack_type'] = arg['attack_type']
    elif synthetic:
        recorder['attack_type'] = driver.get('synthetic.material',
                                             yaml_values.get('synthetic.material', 'live'))
    if arg['output_dir']:
        recorder['output_dir'] = os.path.abspath(os.path.expanduser(arg['output_dir']))
    common = {'package': PACKAGE, 'namespace': arg['namespace'], 'output': 'screen'}
    if flag('composed', arg['composed']):
        exe = os.path.join(get_package_prefix(PACKAGE), 'lib', PACKAGE, 'acquisition')
        if not os.path.exists(exe):
            raise ValueError(f'composed:=true: expected the acquisition executable at {exe},'
                             ' got none (use composed:=false for the separate nodes)')
        return [Node(executable='acquisition', name='acquisition',
                     on_exit=required('acquisition'),
                     parameters=[*files.values(), *extra, {**driver, **recorder}], **common)]
    overrides = {'camera_driver': driver, 'session_recorder': recorder}
    device_depth = driver.get('depth.source', yaml_values.get('depth.source')) == 'device'
    return [Node(executable=n, name=n, parameters=[files[n], *extra, overrides.get(n, {})],
                 on_exit=required(n), **common) for n in NODES
            if not (device_depth and n == 'speckle_depth')]  # the driver publishes depth


def generate_launch_description():
    actions = [DeclareLaunchArgument(name, default_value=default, description=description)
               for name, default, description in ARGUMENTS]
    if not os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        # The shared-memory segment large images need (see config/fastdds_shm.xml).
        profile = os.path.join(get_package_share_directory(PACKAGE), 'config', 'fastdds_shm.xml')
        actions.append(SetEnvironmentVariable('FASTDDS_DEFAULT_PROFILES_FILE', profile))
    actions.append(OpaqueFunction(function=_nodes))
    return LaunchDescription(actions)
