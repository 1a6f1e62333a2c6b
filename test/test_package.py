"""Packaging: package.xml, a pip install into a prefix (the ros2 run layout), and the rule that
the core imports no ROS."""

from __future__ import annotations

import ast
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

import stereofas_ros

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / 'stereofas_ros'
# The pure packages (README "Layout"): no rclpy, no message packages.
PURE = ('contract', 'errors', 'files', 'camera', 'depth', 'align', 'calibration', 'pipeline',
        'sources', 'bag', 'session', 'offline', 'quality', 'dataset')
NODE_NAMES = ['camera_driver', 'speckle_depth', 'd2c_aligner', 'calibration_service',
              'session_recorder', 'bag_replay']
SUBPROCESS_TIMEOUT = 120  # s; a guard against hangs, not a performance assertion


def editable_install() -> tuple[Path | None, str]:
    """The checkout that this interpreter's installed stereofas_ros is an editable install of
    (PEP 610 ``direct_url.json``), or None; and what is installed instead, for a skip reason.

    Read once, at import (before any test runs): the project's ``make`` venv has an editable
    install of its checkout; under colcon the package comes from ``install/`` (not editable)."""
    try:
        dist = importlib.metadata.distribution('stereofas_ros')
    except importlib.metadata.PackageNotFoundError:
        return None, 'no installed stereofas_ros'
    raw = dist.read_text('direct_url.json')
    info = json.loads(raw) if raw else {}
    url = info.get('url', '')
    if not (info.get('dir_info', {}).get('editable') and url.startswith('file://')):
        return None, f'a non-editable stereofas_ros ({dist.locate_file("")})'
    return Path(url.removeprefix('file://')).resolve(), f'an editable install of {url}'


EDITABLE, EDITABLE_WHAT = editable_install()


# -------------------------------------------------------------------------- package.xml

def test_package_xml_is_valid_format_3_ament_python():
    warnings: list[str] = []
    pkg = parse_package(str(REPO / 'package.xml'), warnings=warnings)
    assert warnings == []
    assert pkg.name == 'stereofas_ros'
    assert pkg.package_format == 3
    assert pkg.get_build_type() == 'ament_python'
    exec_depends = {d.name for d in pkg.exec_depends}
    assert exec_depends >= {'rclpy', 'sensor_msgs', 'std_srvs', 'geometry_msgs',
                            'python3-numpy', 'python3-opencv'}
    assert pkg.maintainers
    for person in pkg.maintainers:
        assert person.email
        person.validate()  # catkin_pkg's e-mail check; raises InvalidPackage
    validate_warnings: list[str] = []
    pkg.validate(warnings=validate_warnings)
    assert validate_warnings == []
    assert pkg.licenses == ['Apache-2.0']


def test_versions_agree():
    pkg = parse_package(str(REPO / 'package.xml'))
    setup_py = (REPO / 'setup.py').read_text()
    m = re.search(r"version='([^']+)'", setup_py)
    assert m is not None
    assert pkg.version == m.group(1) == stereofas_ros.__version__


def test_node_wrappers_exist_and_are_executable_in_the_source_tree():
    for name in NODE_NAMES:
        wrapper = REPO / 'scripts' / 'lib' / name
        assert wrapper.is_file(), name
        assert os.access(wrapper, os.X_OK), f'{wrapper} is not executable'
        assert f'stereofas_ros.nodes.{name}' in wrapper.read_text(), name


# --------------------------------------------------------------------- pip install layout

def _ignore(directory: str, names: list[str]) -> set[str]:
    skip = {'.venv', '.git', '.hypothesis', '.pytest_cache', '.ruff_cache', '__pycache__',
            'build', 'install', 'log', 'sessions', 'demo_sessions'}
    return {n for n in names if n in skip or n.endswith('.egg-info')}


@pytest.fixture(scope='module')
def installed(tmp_path_factory):
    """pip install a copy of the repo (without .venv/.git) into a fresh prefix.

    If the camera_driver node does not exist yet, the copy gets a stub module so that the
    install of the ros2-run wrapper (data_files for existing nodes) is still exercised."""
    base = tmp_path_factory.mktemp('pip')
    src = base / 'src'
    shutil.copytree(REPO, src, ignore=_ignore, symlinks=True)
    stubbed = not (REPO / 'stereofas_ros' / 'nodes' / 'camera_driver.py').exists()
    if stubbed:
        (src / 'stereofas_ros' / 'nodes' / 'camera_driver.py').write_text(
            'import argparse\n\n\n'
            'def main(args=None):\n'
            "    argparse.ArgumentParser(prog='camera_driver').parse_args(args)\n\n\n"
            "if __name__ == '__main__':\n"
            '    main()\n'
        )
    prefix = base / 'prefix'
    env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK='1', PIP_NO_INPUT='1')
    # --ignore-installed: without it pip would *uninstall* the venv's editable install of
    # stereofas_ros before installing into the prefix.
    proc = subprocess.run(
        [sys.executable, '-m', 'pip', 'install', '--no-deps', '--no-build-isolation',
         '--no-index', '--ignore-installed', '--quiet', '--prefix', str(prefix), str(src)],
        capture_output=True, text=True, env=env, timeout=SUBPROCESS_TIMEOUT,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sites = sorted(prefix.glob('lib/python*/site-packages'))
    assert len(sites) == 1, sites
    return {'prefix': prefix, 'site': sites[0], 'stubbed': stubbed}


def _run_installed(installed, argv: list[str], **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env['PYTHONPATH'] = str(installed['site'])
    env.pop('AMENT_PREFIX_PATH', None)
    # the wrapper looks for python3 on PATH when the prefix has none: use this interpreter
    env['PATH'] = os.path.dirname(sys.executable) + os.pathsep + env.get('PATH', '')
    return subprocess.run(argv, capture_output=True, text=True, env=env, cwd='/tmp',
                          timeout=SUBPROCESS_TIMEOUT, **kw)


def test_pip_install_gives_the_ros_share_layout(installed):
    prefix = installed['prefix']
    share = prefix / 'share' / 'stereofas_ros'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'stereofas_ros').is_file()
    assert (share / 'package.xml').read_text() == (REPO / 'package.xml').read_text()
    for name in ('ir.yaml', 'rgb.yaml', 'extrinsics.yaml', 'projector.yaml'):
        assert (share / 'config' / 'rig' / name).read_text() == (
            REPO / 'config' / 'rig' / name).read_text()
    if (REPO / 'config' / 'fastdds_shm.xml').exists():
        assert (share / 'config' / 'fastdds_shm.xml').is_file()
    site_pkg = installed['site'] / 'stereofas_ros'
    assert (site_pkg / 'camera' / 'model.py').is_file()
    assert (site_pkg / 'data' / 'patterns' / 'astra' / 'astra_infinity.png').is_file()
    for page in ('index.html', 'console.js', 'console.css'):  # the console's page
        assert (site_pkg / 'console' / 'static' / page).is_file(), page


def test_pip_install_puts_node_executables_where_ros2_run_looks(installed):
    lib = installed['prefix'] / 'lib' / 'stereofas_ros'
    exe = lib / 'camera_driver'
    assert exe.is_file()
    assert os.access(exe, os.X_OK), f'{exe} is not executable'
    for name in NODE_NAMES:  # a wrapper for every node that exists, none for the others
        exists = (REPO / 'stereofas_ros' / 'nodes' / f'{name}.py').exists() or (
            name == 'camera_driver' and installed['stubbed'])
        assert (lib / name).is_file() == exists, name
    if installed['stubbed']:
        # the wrapper finds python and the installed module (stub: argparse --help)
        proc = _run_installed(installed, [str(exe), '--help'])
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert 'usage: camera_driver' in proc.stdout


@pytest.mark.skipif(not (REPO / 'stereofas_ros' / 'nodes' / 'camera_driver.py').exists(),
                    reason='stereofas_ros/nodes/camera_driver.py does not exist yet')
def test_installed_camera_driver_help_exits_0(installed):
    exe = installed['prefix'] / 'lib' / 'stereofas_ros' / 'camera_driver'
    proc = _run_installed(installed, [str(exe), '--help'])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip()


def test_installed_copy_finds_its_share_dir(installed):
    code = (
        'import json, stereofas_ros\n'
        'from stereofas_ros.camera import default_rig_dir, load_rig, share_dir\n'
        'from stereofas_ros.sources.synthetic import PATTERN_DIR\n'
        'rig = load_rig(default_rig_dir())\n'
        'print(json.dumps({"module": stereofas_ros.__file__, "share": str(share_dir()),\n'
        '                  "rig": str(default_rig_dir()), "ir_width": rig.ir.width,\n'
        '                  "pattern": str(PATTERN_DIR)}))\n'
    )
    proc = _run_installed(installed, [sys.executable, '-c', code])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    share = (installed['prefix'] / 'share' / 'stereofas_ros').resolve()
    assert Path(out['module']).resolve().is_relative_to(installed['site'].resolve())
    assert Path(out['share']).resolve() == share
    assert Path(out['rig']).resolve() == share / 'config' / 'rig'
    assert out['ir_width'] == 640
    assert Path(out['pattern']).resolve().is_relative_to(installed['site'].resolve())


@pytest.mark.skipif(EDITABLE != REPO, reason=f"needs the project venv's editable install of"
                    f' {REPO} (make venv); this interpreter has {EDITABLE_WHAT}')
def test_pip_install_into_a_prefix_left_the_editable_install_alone(installed):
    proc = subprocess.run(
        [sys.executable, '-c', 'import stereofas_ros; print(stereofas_ros.__file__)'],
        capture_output=True, text=True, cwd='/tmp', timeout=SUBPROCESS_TIMEOUT,
        env={k: v for k, v in os.environ.items() if k != 'PYTHONPATH'},
    )
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).resolve() == (REPO / 'stereofas_ros' / '__init__.py')


# ------------------------------------------------------------------- core imports no ROS

def _is_ros_module(name: str) -> bool:
    parts = name.split('.')
    return parts[0] == 'rclpy' or parts[0].startswith('rclpy') or any(
        p.endswith('_msgs') or p.endswith('_srvs') for p in parts)


def test_pure_packages_import_no_ros_at_runtime():
    code = (
        'import importlib, json, pkgutil, sys\n'
        f'pure = {PURE!r}\n'
        'names = []\n'
        'for p in pure:\n'
        '    m = importlib.import_module("stereofas_ros." + p)\n'
        '    names.append(m.__name__)\n'
        '    for info in pkgutil.walk_packages(getattr(m, "__path__", []), m.__name__ + "."):\n'
        '        importlib.import_module(info.name)\n'
        '        names.append(info.name)\n'
        'print(json.dumps({"pure": names, "loaded": sorted(sys.modules)}))\n'
    )
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          cwd='/tmp', timeout=SUBPROCESS_TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    expected = {'stereofas_ros.' + str(p.relative_to(PKG).with_suffix('')).replace('/', '.')
                for name in PURE for p in (PKG.glob(f'{name}/**/*.py') if (PKG / name).is_dir()
                                           else [PKG / f'{name}.py'])
                if p.stem != '__init__'}
    assert expected <= set(out['pure'])
    assert {'stereofas_ros.camera.model', 'stereofas_ros.sources.synthetic'} <= expected
    ros = [n for n in out['loaded'] if _is_ros_module(n)]
    assert ros == [], f'the pure packages pulled in ROS modules: {ros}'


def test_is_ros_module_helper():
    assert _is_ros_module('rclpy') and _is_ros_module('rclpy.node')
    assert _is_ros_module('sensor_msgs.msg') and _is_ros_module('std_srvs')
    assert _is_ros_module('rosidl_x.geometry_msgs')
    assert not _is_ros_module('numpy') and not _is_ros_module('rosbags.typesys')


def test_import_linter_contracts_hold():
    """The layering of pyproject.toml ([tool.importlinter]) and the no-ROS rule of the pure
    packages, checked by import-linter itself."""
    pytest.importorskip('importlinter', reason='import-linter is not installed (pip-only:'
                        ' pip install import-linter)')
    code = 'import sys; from importlinter.cli import lint_imports_command as c; sys.exit(c())'
    proc = subprocess.run([sys.executable, '-c', code, '--no-cache'], capture_output=True,
                          text=True, cwd=REPO, timeout=SUBPROCESS_TIMEOUT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Contracts: 2 kept, 0 broken' in proc.stdout


def test_no_private_name_crosses_a_module():
    """``from a import _b`` only inside one module's own tests: a private name never crosses
    a module boundary of the package (ruff's PLC2701 exempts imports inside a package, the
    case this checks; so this is a few lines of ast)."""
    offenders = []
    for path in sorted(PKG.rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and (
                    node.level > 0 or node.module.startswith('stereofas_ros')):
                offenders += [f'{path.relative_to(REPO)}:{node.lineno} {a.name}'
                              for a in node.names if a.name.startswith('_')
                              and not a.name.startswith('__')]
    assert offenders == []


def test_readme_python_example_runs_without_ros():
    """The README's Python block (the core without ROS) runs as written, in a fresh
    interpreter, and loads no ROS module."""
    text = (REPO / 'README.md').read_text(encoding='utf-8')
    blocks = re.findall(r'```python\n(.*?)```', text, flags=re.S)
    assert blocks, 'no python block in the README'
    code = '\n'.join(blocks) + (
        '\nimport json, sys\n'
        'assert depth.depth_mm.dtype.name == "uint16" and out.rgbi.shape[-1] == 4\n'
        'print(json.dumps(sorted(sys.modules)))\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          cwd='/tmp', timeout=SUBPROCESS_TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [n for n in loaded if _is_ros_module(n)] == []


# ------------------------------------------------------------------------- test harness

def test_conftest_removes_its_ros_home(tmp_path):
    """test/conftest.py gives a run its own $ROS_HOME in the temp dir, and removes it when the
    run ends (it used to leave an empty stereofas_test_home_* behind on every run)."""
    tests = tmp_path / 'tests'
    tests.mkdir()
    (tmp_path / 'pytest.ini').write_text('[pytest]\n')
    shutil.copy(REPO / 'test' / 'conftest.py', tests / 'conftest.py')
    (tests / 'test_home.py').write_text(
        'import os\n\n\n'
        'def test_home():\n'
        "    home = os.environ['ROS_HOME']\n"
        "    assert os.path.dirname(home) == os.environ['TMPDIR'], home\n"
        "    assert os.path.basename(home).startswith('stereofas_test_home_'), home\n"
        "    with open(os.path.join(home, 'written_by_a_node'), 'w') as f:\n"
        "        f.write('x')\n")
    tmp = tmp_path / 'tmp'
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp),
               PYTHONPATH=os.pathsep.join(filter(None, [str(REPO),
                                                        os.environ.get('PYTHONPATH')])))
    proc = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
                           str(tests)], capture_output=True, text=True, cwd=tmp_path, env=env,
                          timeout=SUBPROCESS_TIMEOUT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '1 passed' in proc.stdout
    assert sorted(p.name for p in tmp.iterdir()) == []


def test_mypy_is_clean():
    """``make lint``'s mypy: strict on the pure packages, the ROS glue checked leniently
    (pyproject.toml [tool.mypy])."""
    pytest.importorskip('mypy')
    proc = subprocess.run([sys.executable, '-m', 'mypy', '--no-incremental'],
                          capture_output=True, text=True, cwd=REPO, timeout=SUBPROCESS_TIMEOUT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Success: no issues found' in proc.stdout
