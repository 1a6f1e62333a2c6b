"""The package in a colcon workspace, as a ROS user builds and tests it (README "Install",
system ROS 2): a copy of this checkout in ``<ws>/src``, a real ``colcon build`` and ``colcon
test`` on a subset of the suite, and ``source install/setup.bash``.

Skipped where colcon is not installed (requirements/test.txt has colcon-common-extensions;
on a system ROS: apt's python3-colcon-common-extensions). Nothing is written into the
repository: the copy, build/, install/ and log/ are in the test's temporary folder.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'stereofas_ros'
# A subset that runs in seconds: package.xml and versions, the pure synchronizer, the message
# conversions (rclpy's message types from the workspace's environment), and a test that needs
# the project's own venv, which must skip (with its reason) and not fail under colcon.
SUBSET = [
    'test/test_package.py::test_package_xml_is_valid_format_3_ament_python',
    'test/test_package.py::test_versions_agree',
    'test/test_package.py::test_pip_install_into_a_prefix_left_the_editable_install_alone',
    'test/test_sync.py',
    'test/test_conversions.py',
]
TIMEOUT = 300  # s per colcon command; a guard against hangs (the whole test takes ~30 s)


def colcon_executable() -> str | None:
    """colcon beside this interpreter (a venv's), else the one on PATH, else None."""
    beside = Path(sys.executable).with_name('colcon')
    return str(beside) if beside.is_file() else shutil.which('colcon')


COLCON = colcon_executable()
pytestmark = pytest.mark.skipif(
    COLCON is None or shutil.which('bash') is None,
    reason='colcon (pip install colcon-common-extensions; apt: python3-colcon-common-extensions)'
           ' or bash is not installed')


def _ignore(directory: str, names: list[str]) -> set[str]:
    """What a fresh clone does not have: caches, venvs, build products, recordings."""
    skip = {'.venv', '.git', '.hypothesis', '.pytest_cache', '.ruff_cache', '.mypy_cache',
            '__pycache__', 'build', 'install', 'log', 'sessions', 'demo_sessions'}
    return {n for n in names if n in skip or n.endswith('.egg-info')}


def colcon(ws: Path, *args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([str(COLCON), *args], cwd=ws, env=env, capture_output=True,
                          text=True, timeout=TIMEOUT)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """A workspace with a copy of the checkout in src/, built with `colcon build`."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    shutil.copytree(REPO, ws / 'src' / PACKAGE, ignore=_ignore, symlinks=True)
    env = dict(os.environ, COLCON_HOME=str(ws / '.colcon_home'))  # no user defaults/mixins
    env.pop('PYTEST_ADDOPTS', None)  # colcon test passes its own (and --pytest-args) in it
    proc = colcon(ws, 'build', '--packages-select', PACKAGE, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws, env


def test_colcon_build_installs_the_ros_layout(workspace):
    ws, _ = workspace
    prefix = ws / 'install' / PACKAGE
    assert (ws / 'install' / 'setup.bash').is_file()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE).is_file()
    assert (prefix / 'share' / PACKAGE / 'package.xml').is_file()
    assert (prefix / 'share' / PACKAGE / 'launch' / 'demo.launch.py').is_file()
    for exe in ('camera_driver', 'calibration_service', 'stereofas'):
        path = prefix / 'lib' / PACKAGE / exe
        assert path.is_file() and os.access(path, os.X_OK), path


def test_sourcing_install_setup_bash_finds_the_package(workspace):
    """After `source install/setup.bash` (the README's step), ros2 run's lookup (the ament
    index) and Python find the workspace's install, not the checkout."""
    ws, env = workspace
    code = ('import stereofas_ros; from ament_index_python.packages import get_package_prefix;'
            f' print(get_package_prefix("{PACKAGE}")); print(stereofas_ros.__file__)')
    script = 'source install/setup.bash && cd / && exec "$0" -c "$1"'
    proc = subprocess.run(['bash', '-c', script, sys.executable, code], cwd=ws, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    prefix, module = proc.stdout.split()
    install = (ws / 'install' / PACKAGE).resolve()
    assert Path(prefix).resolve() == install
    assert Path(module).resolve().is_relative_to(install)


def test_colcon_test_runs_pytest_and_passes(workspace):
    """`colcon test` runs pytest (extras_require['test'] names it; without it colcon fell back
    to unittest and ran 0 tests): tests ran, none failed, and colcon test-result agrees."""
    ws, env = workspace
    proc = colcon(ws, 'test', '--packages-select', PACKAGE, '--return-code-on-test-failure',
                  '--event-handlers', 'console_direct+', '--pytest-args', *SUBSET, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Ran 0 tests' not in proc.stdout + proc.stderr
    suite = ET.parse(ws / 'build' / PACKAGE / 'pytest.xml').getroot()
    suite = suite if suite.tag == 'testsuite' else suite.find('testsuite')
    assert suite is not None and suite.get('name') == 'pytest'
    counts = {k: int(suite.get(k, 0)) for k in ('tests', 'failures', 'errors', 'skipped')}
    assert counts['tests'] >= 80 and counts['failures'] == counts['errors'] == 0, counts
    skipped = [c for c in suite.iter('testcase') if c.find('skipped') is not None]
    assert [c.get('name') for c in skipped] == [
        'test_pip_install_into_a_prefix_left_the_editable_install_alone']
    assert "needs the project venv's editable install" in skipped[0].find('skipped').get(
        'message', '')
    result = colcon(ws, 'test-result', '--test-result-base', f'build/{PACKAGE}', env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    m = re.search(r'Summary: (\d+) tests, (\d+) errors, (\d+) failures, (\d+) skipped',
                  result.stdout)
    assert m is not None, result.stdout
    assert tuple(map(int, m.groups())) == (counts['tests'], 0, 0, 1)
