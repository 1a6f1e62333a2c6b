"""DDS set-up applied by every entry point before ``rclpy.init``."""

from __future__ import annotations

import os
from pathlib import Path

from stereofas_ros.camera import share_dir

PROFILE_VARS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def fastdds_profile_path() -> Path:
    """The shipped Fast DDS profile (16 MB shared-memory segment)."""
    return share_dir() / 'config' / 'fastdds_shm.xml'


def apply_default_dds_profile(environ: dict[str, str] | None = None) -> str | None:
    """Point Fast DDS at the shipped profile unless the user chose a profile or another RMW.

    Returns the profile path that was set, or None when nothing was changed. Fast DDS reads the
    variable when the participant is created, so call this before ``rclpy.init``.
    """
    env = os.environ if environ is None else environ
    if any(env.get(v) for v in PROFILE_VARS):
        return None
    rmw = env.get('RMW_IMPLEMENTATION', '')
    if rmw and rmw != 'rmw_fastrtps_cpp':
        return None
    path = fastdds_profile_path()
    if not path.is_file():
        return None
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(path)
    return str(path)
