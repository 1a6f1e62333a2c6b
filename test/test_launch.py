"""The launch files without the ``launch`` package (it has no wheel): their arguments and
descriptions, and the nodes and parameters they start, through a stub of the launch API.

test_launch_ros2cli.py runs them with the real ``ros2 launch`` when that is there.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'launch'
CONFIG = ROOT / 'config'
LAUNCH_FILES = sorted(p.name for p in LAUNCH.glob('*.launch.py'))
ACQUISITION_NODES = ('camera_driver', 'speckle_depth', 'd2c_aligner', 'session_recorder')
NODE_CONFIGS = (*ACQUISITION_NODES, 'bag_replay', 'calibration_service')


class Action:
    """Any launch action or helper: keeps what it was given."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args
        self.kwargs = kwargs


def _classes(module: types.ModuleType, names: str) -> types.ModuleType:
    for name in names.split():
        setattr(module, name, type(name, (Action,), {}))
    return module


class Context:
    """What an OpaqueFunction reads of a LaunchContext."""

    def __init__(self, configurations: dict[str, str]) -> None:
        self.launch_configurations = configurations


@pytest.fixture
def stub_launch(monkeypatch, tmp_path):
    """The launch API as recording stubs; the package share folder is the source tree and its
    prefix ``tmp_path/prefix`` (no acquisition executable unless a test makes one)."""
    prefix = tmp_path / 'prefix'
    (prefix / 'lib' / 'stereofas_ros').mkdir(parents=True)
    modules = {
        'launch': types.ModuleType('launch'),
        'launch.launch_description': _classes(types.ModuleType('launch.launch_description'),
                                              'LaunchDescription'),
        'launch.actions': _classes(types.ModuleType('launch.actions'),
                                   'DeclareLaunchArgument OpaqueFunction SetEnvironmentVariable'
                                   ' IncludeLaunchDescription EmitEvent LogInfo'
                                   ' RegisterEventHandler TimerAction'),
        'launch.event_handlers': _classes(types.ModuleType('launch.event_handlers'),
                                          'OnProcessExit'),
        'launch.events': _classes(types.ModuleType('launch.events'), 'Shutdown'),
        'launch.launch_description_sources': _classes(
            types.ModuleType('launch.launch_description_sources'),
            'PythonLaunchDescriptionSource'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': _classes(types.ModuleType('launch_ros.actions'), 'Node'),
        'ament_index_python': types.ModuleType('ament_index_python'),
        'ament_index_python.packages': types.ModuleType('ament_index_python.packages'),
    }
    modules['ament_index_python.packages'].get_package_share_directory = lambda pkg: str(ROOT)
    modules['ament_index_python.packages'].get_package_prefix = lambda pkg: str(prefix)
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.delenv('FASTDDS_DEFAULT_PROFILES_FILE', raising=False)
    return prefix


def load(name: str) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name.replace('.', '_'), LAUNCH / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def arguments(description) -> dict[str, Action]:
    return {a.args[0]: a for a in description.args[0]
            if type(a).__name__ == 'DeclareLaunchArgument'}


def run(name: str, given: dict[str, str] | None = None) -> list[Action]:
    """generate_launch_description(), then its OpaqueFunction with the arguments' defaults
    and ``given`` (as ros2 launch fills LaunchContext.launch_configurations)."""
    description = load(name).generate_launch_description()
    config = {k: a.kwargs.get('default_value') for k, a in arguments(description).items()}
    config.update(given or {})
    missing = [k for k, v in config.items() if v is None]
    assert not missing, f'required arguments not given: {missing}'
    opaque = [a for a in description.args[0] if type(a).__name__ == 'OpaqueFunction']
    assert len(opaque) == 1
    return opaque[0].kwargs['function'](Context(config))


def nodes(actions: list[Action]) -> dict[str, Action]:
    return {a.kwargs['name']: a for a in actions if type(a).__name__ == 'Node'}


def overrides(node: Action) -> dict[str, Any]:
    """The node's parameters given as values (files are the YAMLs before them)."""
    merged: dict[str, Any] = {}
    for p in node.kwargs['parameters']:
        if isinstance(p, dict):
            merged.update(p)
    return merged


def files(node: Action) -> list[str]:
    return [Path(p).name for p in node.kwargs['parameters'] if isinstance(p, str)]


# -- arguments and descriptions ---------------------------------------------------------------


def test_the_design_s_launch_files_exist():
    assert {'acquisition.launch.py', 'replay.launch.py', 'calibration.launch.py',
            'demo.launch.py'} <= set(LAUNCH_FILES)


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_every_declared_argument_has_a_description_in_the_source(name):
    tree = ast.parse((LAUNCH / name).read_text(encoding='utf-8'))
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and getattr(n.func, 'id', getattr(n.func, 'attr', '')) == 'DeclareLaunchArgument']
    for call in calls:
        keywords = {k.arg: k.value for k in call.keywords}
        assert 'description' in keywords, f'{name}:{call.lineno}: no description'
        value = keywords['description']
        assert not (isinstance(value, ast.Constant) and not value.value), (
            f'{name}:{call.lineno}: empty description')


@pytest.mark.parametrize('name', [n for n in LAUNCH_FILES if n != 'demo.launch.py'])
def test_every_argument_has_a_non_empty_description(stub_launch, name):
    declared = arguments(load(name).generate_launch_description())
    assert declared
    for arg_name, action in declared.items():
        description = action.kwargs.get('description')
        assert isinstance(description, str) and len(description.strip()) > 10, (
            f'{name}: {arg_name} has the description {description!r}')


def test_acquisition_arguments(stub_launch):
    declared = arguments(load('acquisition.launch.py').generate_launch_description())
    assert {'composed', 'source', 'material', 'distance', 'subject_id', 'attack_type',
            'pai_id', 'lighting', 'operator', 'notes', 'record', 'output_dir',
            'params_file'} <= set(declared)
    assert declared['composed'].kwargs['default_value'] == 'true'
    assert declared['record'].kwargs['default_value'] == 'false'


def test_demo_is_acquisition_with_separate_nodes(stub_launch):
    (include,) = load('demo.launch.py').generate_launch_description().args[0]
    assert type(include).__name__ == 'IncludeLaunchDescription'
    assert include.args[0].args[0].endswith('launch/acquisition.launch.py')
    assert dict(include.kwargs['launch_arguments']) == {'composed': 'false'}


def test_the_dds_profile_is_set_unless_the_user_chose_one(stub_launch, monkeypatch):
    actions = load('acquisition.launch.py').generate_launch_description().args[0]
    (env,) = [a for a in actions if type(a).__name__ == 'SetEnvironmentVariable']
    assert env.args[0] == 'FASTDDS_DEFAULT_PROFILES_FILE'
    assert Path(env.args[1]) == CONFIG / 'fastdds_shm.xml'
    monkeypatch.setenv('FASTDDS_DEFAULT_PROFILES_FILE', '/my/profile.xml')
    actions = load('acquisition.launch.py').generate_launch_description().args[0]
    assert not [a for a in actions if type(a).__name__ == 'SetEnvironmentVariable']


# -- the nodes they start -------------------------------------------------------------------


def test_acquisition_separate_nodes(stub_launch):
    started = nodes(run('acquisition.launch.py', {
        'composed': 'false', 'record': 'true', 'subject_id': '01', 'material': 'print',
        'distance': '1', 'fps': '15', 'notes': 'two words', 'output_dir': 'out'}))
    assert set(started) == set(ACQUISITION_NODES)
    for name, node in started.items():
        assert node.kwargs['executable'] == name and node.kwargs['namespace'] == 'camera'
        assert files(node) == [f'{name}.yaml']
        assert _ends_the_launch(node), f'{name} can die while the launch goes on'
    driver = overrides(started['camera_driver'])
    assert driver == {'synthetic.material': 'print', 'synthetic.distance_m': 1.0, 'fps': 15.0}
    assert isinstance(driver['fps'], float)  # an integer typed for a double
    recorder = overrides(started['session_recorder'])
    assert recorder['subject_id'] == '01'  # stays a string
    assert recorder['autostart'] is True
    assert recorder['attack_type'] == 'print'  # the synthetic material by default
    assert recorder['distance_m'] == 1.0 and recorder['notes'] == 'two words'
    assert recorder['output_dir'] == str(Path.cwd() / 'out')
    assert overrides(started['speckle_depth']) == {} == overrides(started['d2c_aligner'])


def _ends_the_launch(node: Action) -> bool:
    return any(type(a).__name__ == 'EmitEvent' and type(a.kwargs['event']).__name__ == 'Shutdown'
               for a in node.kwargs.get('on_exit') or [])


def test_acquisition_defaults_keep_the_yaml_values(stub_launch):
    started = nodes(run('acquisition.launch.py', {'composed': 'false'}))
    assert overrides(started['camera_driver']) == {}
    # the synthetic scene's distance and material are the session's metadata
    assert overrides(started['session_recorder']) == {
        'autostart': False, 'distance_m': 0.5, 'attack_type': 'live'}
    started = nodes(run('acquisition.launch.py', {'composed': 'false', 'source': 'opencv',
                                                  'rgb_device': '/dev/video4'}))
    assert overrides(started['camera_driver']) == {'source': 'opencv',
                                                   'opencv.rgb_device': '/dev/video4'}
    assert overrides(started['session_recorder']) == {'autostart': False}  # unknown distance


def test_acquisition_with_the_device_depth_runs_no_speckle_depth(stub_launch):
    started = nodes(run('acquisition.launch.py', {
        'composed': 'false', 'source': 'orbbec', 'playback_file': '/data/take.bag',
        'depth_source': 'device'}))
    assert 'speckle_depth' not in started  # two depth/image_raw publishers otherwise
    assert overrides(started['camera_driver']) == {
        'source': 'orbbec', 'orbbec.playback_file': '/data/take.bag', 'depth.source': 'device'}
    assert 'speckle_depth' in nodes(run('acquisition.launch.py', {'composed': 'false'}))


def test_acquisition_composed(stub_launch, tmp_path):
    with pytest.raises(ValueError, match='composed:=false'):
        run('acquisition.launch.py')  # no acquisition executable installed
    (stub_launch / 'lib' / 'stereofas_ros' / 'acquisition').write_text('')
    params = tmp_path / 'mine.yaml'
    params.write_text('/**:\n  ros__parameters:\n    synthetic.distance_m: 0.7\n')
    (node,) = run('acquisition.launch.py', {'record': 'true', 'subject_id': 's-1',
                                            'params_file': str(params)})
    assert node.kwargs['executable'] == 'acquisition' and node.kwargs['name'] == 'acquisition'
    assert node.kwargs['namespace'] == 'camera' and _ends_the_launch(node)
    assert files(node) == [f'{n}.yaml' for n in ACQUISITION_NODES] + ['mine.yaml']
    # one dict with the driver's and the recorder's names; the params_file's distance recorded
    assert overrides(node) == {'autostart': True, 'subject_id': 's-1', 'distance_m': 0.7,
                               'attack_type': 'live'}


@pytest.mark.parametrize('given, message', [
    ({'distance': 'near'}, 'distance: expected a number'),
    ({'fps': 'fast'}, 'fps: expected a number'),
    ({'record': 'yes please'}, 'record: expected true or false'),
    ({'composed': 'maybe'}, 'composed: expected true or false'),
    ({'params_file': '/nonexistent/p.yaml'}, 'params_file: expected a YAML file'),
])
def test_acquisition_bad_arguments_are_one_clear_error(stub_launch, given, message):
    with pytest.raises(ValueError, match=message):
        run('acquisition.launch.py', {'composed': 'false', **given})


def _session(tmp_path: Path) -> Path:
    from stereofas_ros.session import SessionMetadata, write_session_yaml

    folder = tmp_path / 'session'
    (folder / 'bag').mkdir(parents=True)
    metadata = SessionMetadata.create(subject_id='s-9', attack_type='replay', pai_id='tab-1',
                                      distance_m=0.6, notes='tablet')
    write_session_yaml(folder, metadata, {})
    return folder / 'bag'


def test_replay(stub_launch, tmp_path):
    with pytest.raises(AssertionError, match='bag'):
        run('replay.launch.py')  # bag is required
    with pytest.raises(ValueError, match='no such path'):
        run('replay.launch.py', {'bag': str(tmp_path / 'nothing')})
    bag = _session(tmp_path)
    actions = run('replay.launch.py', {'bag': str(bag), 'rate': '2'})
    started = nodes(actions)
    assert set(started) == {'bag_replay', 'speckle_depth', 'd2c_aligner'}
    replay = overrides(started['bag_replay'])
    assert replay == {'bag': str(bag), 'loop': False, 'rate': 2.0, 'delay': 2.0,
                      'topics': ['rgb/*', 'ir/*', 'speckle/*', 'extrinsics/*']}
    assert files(started['bag_replay']) == ['bag_replay.yaml']
    (handler,) = [a for a in actions if type(a).__name__ == 'RegisterEventHandler']
    assert handler.args[0].kwargs['target_action'] is started['bag_replay']
    # looping: no shutdown at the end; record: the source session's metadata
    actions = run('replay.launch.py', {'bag': str(bag), 'loop': 'true', 'record': 'true',
                                       'subject_id': 'x-1', 'output_dir': str(tmp_path / 'o')})
    assert not [a for a in actions if type(a).__name__ == 'RegisterEventHandler']
    assert all(_ends_the_launch(n) for n in nodes(actions).values())
    recorder = overrides(nodes(actions)['session_recorder'])
    assert recorder == {'autostart': True, 'subject_id': 'x-1', 'attack_type': 'replay',
                        'pai_id': 'tab-1', 'lighting': '', 'distance_m': 0.6, 'operator': '',
                        'notes': f'tablet\nreprocessed from {bag}',
                        'output_dir': str(tmp_path / 'o')}
    for node_name, node in nodes(actions).items():
        _check_types(node_name, node)


def _check_types(node_name: str, node: Action) -> None:
    specs = _specs(node_name)
    for key, value in overrides(node).items():
        assert key in specs, f'{node_name} has no parameter {key}'
        assert type(value) is type(specs[key].default), f'{node_name} {key}: {value!r}'
        assert specs[key].reason_to_reject(value) is None, f'{node_name} {key}: {value!r}'


def test_calibration(stub_launch):
    started = nodes(run('calibration.launch.py', {'board': 'chessboard', 'board_cols': '9',
                                                  'board_spacing_m': '0.025',
                                                  'output_dir': '/tmp/c'}))
    assert set(started) == {'camera_driver', 'calibration_service'}
    assert all(_ends_the_launch(n) for n in started.values())
    assert files(started['calibration_service']) == ['calibration_service.yaml']
    assert overrides(started['camera_driver']) == {
        'synthetic.scene': 'board', 'fps': 10.0, 'synthetic.board': 'chessboard',
        'synthetic.board_cols': 9, 'synthetic.board_spacing_m': 0.025}
    assert overrides(started['calibration_service']) == {
        'board': 'chessboard', 'board_cols': 9, 'board_spacing_m': 0.025, 'output_dir': '/tmp/c'}
    with pytest.raises(ValueError, match='board_rows: expected an integer'):
        run('calibration.launch.py', {'board_rows': '6.5'})


# -- the YAMLs and the nodes' parameters ----------------------------------------------------


def _yaml(name: str) -> dict[str, Any]:
    data = yaml.safe_load((CONFIG / f'{name}.yaml').read_text(encoding='utf-8'))
    assert list(data) == ['/**'] and list(data['/**']) == ['ros__parameters']
    return data['/**']['ros__parameters']


def _specs(name: str) -> dict[str, Any]:
    pytest.importorskip('rclpy')
    return importlib.import_module(f'stereofas_ros.nodes.{name}').SPEC_BY_NAME


@pytest.mark.parametrize('name', NODE_CONFIGS)
def test_each_node_yaml_holds_its_parameters_with_their_types(name):
    values, specs = _yaml(name), _specs(name)
    assert set(values) <= set(specs), f'not parameters of {name}: {set(values) - set(specs)}'
    for key, value in values.items():
        default = specs[key].default
        assert type(value) is type(default), f'{name}.yaml {key}: {value!r} vs {default!r}'
        assert specs[key].reason_to_reject(value) is None
    left_out = {k for k in set(specs) - set(values) if not k.startswith(('qos.', 'sub_qos.'))}
    assert left_out <= {'bag'}, f'{name}.yaml lacks {left_out}'


def test_the_acquisition_yamls_agree_on_shared_names():
    seen: dict[str, tuple[str, Any]] = {}
    for name in ACQUISITION_NODES:
        for key, value in _yaml(name).items():
            if key in seen:
                assert seen[key][1] == value, f'{key}: {seen[key]} vs {name}: {value!r}'
            seen[key] = (name, value)


def test_the_sensor_mode_yaml_sets_parameters_of_the_acquisition_graph():
    """config/sensor_1280x800.yaml: every name a parameter of the acquisition node (and so
    of one of the separate nodes), of its type and valid, at the sensor's resolution."""
    driver = _specs('camera_driver')
    own = importlib.import_module('stereofas_ros.nodes.acquisition').OWN_BY_NAME
    values, specs = _yaml('sensor_1280x800'), {**driver, **own}
    assert set(values) <= set(specs), f'not acquisition parameters: {set(values) - set(specs)}'
    for key, value in values.items():
        assert type(value) is type(specs[key].default), f'{key}: {value!r}'
        assert specs[key].reason_to_reject(value) is None
    assert (values['ir.width'], values['ir.height']) == (1280, 800)
    separate = set().union(*(_specs(n) for n in ACQUISITION_NODES))
    assert set(values) <= separate


@pytest.mark.parametrize('name, given', [
    ('acquisition.launch.py', {'composed': 'false', 'record': 'true', 'subject_id': 'a',
                               'attack_type': 'print', 'pai_id': 'p', 'lighting': 'dim',
                               'operator': 'o', 'notes': 'n', 'distance': '0.4', 'fps': '20',
                               'source': 'opencv', 'rgb_device': '2', 'ir_device': '3',
                               'material': 'print', 'output_dir': '/tmp/x'}),
    ('calibration.launch.py', {'board': 'acircles', 'board_cols': '4', 'board_rows': '11',
                               'board_spacing_m': '0.02', 'min_views': '12',
                               'output_dir': '/tmp/c', 'source': 'opencv', 'rgb_device': '2',
                               'ir_device': '3'}),
])
def test_launch_files_pass_only_declared_parameters_of_the_right_type(stub_launch, name,
                                                                     given):
    for node_name, node in nodes(run(name, given)).items():
        _check_types(node_name, node)
