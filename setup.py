"""Build script (ament_python). Works with colcon and with plain pip.

pip ignores setup.cfg's ``install_scripts``; the node executables are therefore also installed
as small wrappers in ``lib/stereofas_ros/`` through ``data_files`` so that
``ros2 run stereofas_ros <exe>`` finds them after ``pip install .`` as well as after colcon.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'stereofas_ros'
NODES = [
    'camera_driver',
    'speckle_depth',
    'd2c_aligner',
    'calibration_service',
    'session_recorder',
    'bag_replay',
    'acquisition',
    'console',
]
# Only the nodes that exist get entry points; later issues add the others.
AVAILABLE = [n for n in NODES if glob(f'{PACKAGE}/nodes/{n}.py')]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['data/patterns/*/*', 'console/static/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', sorted(glob('config/*.yaml') + glob('config/*.xml'))),
        (f'share/{PACKAGE}/config/rig', sorted(glob('config/rig/*'))),
        (f'share/{PACKAGE}/launch', sorted(glob('launch/*.py'))),
        (f'lib/{PACKAGE}', [f'scripts/lib/{n}' for n in AVAILABLE]),
    ],
    # rosbags: bag/mcapchunks.py patches the 0.11 writer's internals (others: plain writer).
    install_requires=['numpy', 'opencv-python-headless', 'numba', 'PyYAML',
                      'rosbags>=0.11,<0.12',
                      'mcap>=1.6,<2', 'scikit-image',
                      # stereofas dataset: Dask campaigns, Parquet manifest, bar, charts
                      'dask', 'distributed', 'pyarrow', 'tqdm', 'matplotlib',
                      # the operator console's web server (stereofas_ros/console/app.py)
                      'aiohttp>=3.9,<4'],
    extras_require={
        # What the test suite imports or runs; with 'pytest' here `colcon test` runs pytest
        # (without it colcon falls back to unittest and finds 0 tests). package.xml has the
        # rosdep keys of the same list.
        'test': ['pytest', 'pytest-timeout', 'hypothesis', 'mcap-ros2-support', 'catkin-pkg',
                 'import-linter'],
        # The Orbbec SDK v2 wheel for source: orbbec. Install it with --no-deps
        # (requirements/orbbec.txt): its declared dependencies pin numpy<2.
        'orbbec': ['pyorbbecsdk2==2.1.2'],
        # ROS 2 "kilted" from PyPI wheels, for machines without a system ROS 2.
        'ros': [
            'ros-rclpy', 'ros-sensor-msgs', 'ros-std-srvs', 'ros-geometry-msgs',
            'ros-rosgraph-msgs', 'ros-rmw-fastrtps-cpp', 'ros-diagnostic-msgs',
        ],
    },
    zip_safe=True,
    maintainer='stereofas_ros maintainers',
    maintainer_email='maintainers@stereofas.org',
    description='Multimodal face acquisition for face anti-spoofing (ROS 2).',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [f'{n} = {PACKAGE}.nodes.{n}:main' for n in AVAILABLE]
        + [f'stereofas = {PACKAGE}.cli:main'],
    },
)
