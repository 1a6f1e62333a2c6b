"""Replay a session through depth and D2C again, optionally recording the processed session.

    ros2 launch stereofas_ros replay.launch.py bag:=sessions/20250101T120000Z_s-001/bag
    ros2 launch stereofas_ros replay.launch.py bag:=... rate:=0.5 loop:=true
    ros2 launch stereofas_ros replay.launch.py bag:=... record:=true output_dir:=processed

bag_replay plays the bag's camera topics (rgb/*, ir/*, speckle/*, extrinsics/*: the bag's own
depth and aligned topics are not played, they are computed again) into speckle_depth and
d2c_aligner. record:=true adds a session_recorder that records the replayed and the computed
topics as a new session, with the metadata of the bag's session.yaml (arguments override it).
Parameters: config/bag_replay.yaml, speckle_depth.yaml, d2c_aligner.yaml, session_recorder.yaml,
then ``params_file``, then the arguments given here; an argument left empty keeps the YAMLs'
value. When the bag ends (loop:=false) everything stops, the recorder closing its session.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
    SetEnvironmentVariable,
    TimerAction,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.launch_description import LaunchDescription
from launch_ros.actions import Node

from stereofas_ros.ros.launch_args import flag, number, required

PACKAGE = 'stereofas_ros'
PLAYED = ['rgb/*', 'ir/*', 'speckle/*', 'extrinsics/*']  # the inputs of depth and D2C
METADATA = ('subject_id', 'attack_type', 'pai_id', 'lighting', 'operator', 'notes')
SETTLE_S = 2.0  # after the bag ends: time for the last frames to go through depth and D2C
ARGUMENTS = (  # name, default, description
    ('bag', None, "the rosbag2 folder (or .mcap file) to play, e.g. a session folder's bag/"),
    ('rate', '', 'playback speed factor (0.5: half speed); empty: the YAML value (1.0)'),
    ('loop', 'false', 'true: start over at the end (depth and D2C follow each pass)'),
    ('delay', '2.0', 'seconds to wait before the first message, for the nodes to connect'),
    ('record', 'false', 'true: record the replayed and computed topics as a new session'),
    ('output_dir', '', 'record:=true: folder that receives the session folder; empty: the'
     ' YAML value (sessions, relative to the current directory)'),
    ('subject_id', '', "record:=true: session metadata; empty: the bag's session.yaml value"),
    ('attack_type', '', "record:=true: session metadata; empty: the bag's session.yaml value"),
    ('pai_id', '', "record:=true: session metadata; empty: the bag's session.yaml value"),
    ('lighting', '', "record:=true: session metadata; empty: the bag's session.yaml value"),
    ('operator', '', "record:=true: session metadata; empty: the bag's session.yaml value"),
    ('notes', '', "record:=true: session metadata; empty: the bag's session.yaml notes; both"
     " get a line 'reprocessed from <bag>'"),
    ('params_file', '', 'a YAML file of node parameters (/**: ros__parameters: form), applied'
     ' after the shipped config/*.yaml and before these arguments'),
    ('namespace', 'camera', 'namespace of the nodes and topics (as recorded: camera)'),
)


def _source_metadata(bag):
    """The metadata of the session the bag belongs to (``<session>/bag``), or {}."""
    from stereofas_ros.contract import SESSION_YAML
    from stereofas_ros.errors import StereofasError
    from stereofas_ros.session import read_session_yaml

    folder = os.path.dirname(bag.rstrip('/')) if os.path.isdir(bag) else os.path.dirname(
        os.path.dirname(bag))
    if not os.path.isfile(os.path.join(folder, SESSION_YAML)):
        return {}
    try:
        metadata, _ = read_session_yaml(folder)
    except StereofasError:
        return {}
    values = metadata.to_dict()
    return {k: values[k] for k in (*METADATA, 'distance_m') if values.get(k) is not None}


def _nodes(context):
    arg = {name: context.launch_configurations.get(name, '').strip() for name, _, _ in ARGUMENTS}
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    bag = os.path.abspath(os.path.expanduser(arg['bag']))
    if not os.path.exists(bag):
        raise ValueError(f'bag: expected a rosbag2 folder or file, got {arg["bag"]!r}'
                         ' (no such path)')
    extra = []
    if arg['params_file']:
        extra = [os.path.abspath(os.path.expanduser(arg['params_file']))]
        if not os.path.isfile(extra[0]):
            raise ValueError(f'params_file: expected a YAML file, got {arg["params_file"]!r}')
    loop = flag('loop', arg['loop'])
    replay = {'bag': bag, 'loop': loop, 'topics': PLAYED, 'delay': number('delay', arg['delay'])}
    if arg['rate']:
        replay['rate'] = number('rate', arg['rate'])
    common = {'package': PACKAGE, 'namespace': arg['namespace'], 'output': 'screen'}
    # at the end of the bag: the handler below; looping, it ends only on an error
    player = Node(executable='bag_replay', name='bag_replay', **common,
                  on_exit=required('bag_replay') if loop else None,
                  parameters=[os.path.join(config, 'bag_replay.yaml'), *extra, replay])
    actions = [player] + [
        Node(executable=n, name=n, parameters=[os.path.join(config, f'{n}.yaml'), *extra],
             on_exit=required(n), **common) for n in ('speckle_depth', 'd2c_aligner')]
    if flag('record', arg['record']):
        recorder = {'autostart': True, **_source_metadata(bag)}
        recorder.update({k: arg[k] for k in METADATA if arg[k]})
        recorder['notes'] = f"{recorder.get('notes', '')}\nreprocessed from {bag}".strip()
        if arg['output_dir']:
            recorder['output_dir'] = os.path.abspath(os.path.expanduser(arg['output_dir']))
        actions.append(Node(executable='session_recorder', name='session_recorder',
                            on_exit=required('session_recorder'), **common,
                            parameters=[os.path.join(config, 'session_recorder.yaml'), *extra,
                                        recorder]))
    if not loop:
        actions.append(RegisterEventHandler(OnProcessExit(target_action=player, on_exit=[
            LogInfo(msg=f'bag_replay has finished: stopping in {SETTLE_S:g} s'),
            TimerAction(period=SETTLE_S, actions=[
                EmitEvent(event=Shutdown(reason='the bag has been played'))])])))
    return actions


def generate_launch_description():
    actions = [DeclareLaunchArgument(name, description=description) if default is None else
               DeclareLaunchArgument(name, default_value=default, description=description)
               for name, default, description in ARGUMENTS]
    if not os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        # The shared-memory segment large images need (see config/fastdds_shm.xml).
        profile = os.path.join(get_package_share_directory(PACKAGE), 'config', 'fastdds_shm.xml')
        actions.append(SetEnvironmentVariable('FASTDDS_DEFAULT_PROFILES_FILE', profile))
    actions.append(OpaqueFunction(function=_nodes))
    return LaunchDescription(actions)
