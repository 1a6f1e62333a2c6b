"""The rig: one module's whole calibration (IR and RGB cameras, T_rgb_from_ir, the speckle
projector) in one folder, and where the shipped default rig lives."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from stereofas_ros.camera.extrinsics import Extrinsics
from stereofas_ros.camera.files import (
    load_camera_model,
    load_extrinsics,
    load_yaml,
    save_camera_model,
    save_extrinsics,
)
from stereofas_ros.camera.model import CameraModel
from stereofas_ros.errors import CalibrationError
from stereofas_ros.files import atomic_write_text

RIG_FILES = {'ir': 'ir.yaml', 'rgb': 'rgb.yaml', 'extrinsics': 'extrinsics.yaml',
             'projector': 'projector.yaml'}


# ------------------------------------------------------------------------ projector YAML

@dataclass(frozen=True)
class Projector:
    """The laser speckle projector of a monocular structured-light module.

    baseline_m: projector position along the IR camera's +x axis (negative: the other side).
    z0_m: distance of the reference plane. reference: path of the 16-bit PNG recorded at z0
    (relative paths are relative to the YAML's folder), or '' when none was recorded.
    """

    baseline_m: float
    z0_m: float
    reference: str = ''

    def validate(self) -> None:
        if not (math.isfinite(self.baseline_m) and self.baseline_m != 0.0):
            raise CalibrationError(f'expected a finite non-zero baseline, got {self.baseline_m}')
        if not (math.isfinite(self.z0_m) and self.z0_m > 0.0):
            raise CalibrationError(f'expected a positive z0, got {self.z0_m}')


def load_projector(path: str | os.PathLike[str]) -> Projector:
    data = load_yaml(path)
    try:
        proj = Projector(float(data['baseline']), float(data['z0']),
                         str(data.get('reference', '') or ''))
    except (KeyError, TypeError, ValueError):
        raise CalibrationError(
            f'{path}: expected baseline (m) and z0 (m), got {data!r}'
        ) from None
    try:
        proj.validate()
    except CalibrationError as exc:
        raise CalibrationError(f'{path}: {exc}') from None
    if proj.reference and not os.path.isabs(proj.reference):
        proj = Projector(proj.baseline_m, proj.z0_m,
                         str(Path(path).parent / proj.reference))
    return proj


def save_projector(path: str | os.PathLike[str], proj: Projector) -> Path:
    proj.validate()
    text = ('# speckle projector: baseline along the IR camera x axis (m), reference plane'
            ' distance z0 (m), reference image (16-bit PNG) recorded at z0\n')
    text += yaml.safe_dump({'baseline': proj.baseline_m, 'z0': proj.z0_m,
                            'reference': proj.reference}, sort_keys=False)
    return atomic_write_text(path, text)


# ----------------------------------------------------------------------------------- rig

@dataclass(frozen=True)
class Rig:
    """Everything one module's calibration holds."""

    ir: CameraModel
    rgb: CameraModel
    T_rgb_from_ir: Extrinsics
    projector: Projector

    def at_resolution(self, ir_size: tuple[int, int], rgb_size: tuple[int, int]) -> Rig:
        """The rig with its cameras rescaled to (width, height) stream sizes."""
        return Rig(self.ir.scaled(*ir_size), self.rgb.scaled(*rgb_size), self.T_rgb_from_ir,
                   self.projector)


def load_rig(folder: str | os.PathLike[str]) -> Rig:
    """Load ``ir.yaml``, ``rgb.yaml``, ``extrinsics.yaml`` and ``projector.yaml``."""
    d = Path(folder)
    return Rig(
        ir=load_camera_model(d / RIG_FILES['ir']),
        rgb=load_camera_model(d / RIG_FILES['rgb']),
        T_rgb_from_ir=load_extrinsics(d / RIG_FILES['extrinsics']),
        projector=load_projector(d / RIG_FILES['projector']),
    )


def save_rig(folder: str | os.PathLike[str], rig: Rig) -> None:
    d = Path(folder)
    save_camera_model(d / RIG_FILES['ir'], rig.ir)
    save_camera_model(d / RIG_FILES['rgb'], rig.rgb)
    save_extrinsics(d / RIG_FILES['extrinsics'], rig.T_rgb_from_ir)
    save_projector(d / RIG_FILES['projector'], rig.projector)


def share_dir() -> Path:
    """The package's data folder (``config/``'s parent) in a source tree or any install.

    Looks beside the source tree first (editable installs, tests), then walks up from this
    file to a ``share/stereofas_ros`` (pip or colcon prefixes), then AMENT_PREFIX_PATH.
    """
    here = Path(__file__).resolve()
    src = here.parents[2]
    if (src / 'config' / 'rig').is_dir() and (src / 'package.xml').is_file():
        return src
    candidates = [p / 'share' / 'stereofas_ros' for p in here.parents]
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / 'stereofas_ros')
    for c in candidates:
        if (c / 'config' / 'rig').is_dir():
            return c
    raise CalibrationError(
        'expected the stereofas_ros config folder (source tree or share/stereofas_ros), got none'
    )


def default_rig_dir() -> Path:
    """The folder of the shipped default rig (the paper's calibration at stream resolution)."""
    return share_dir() / 'config' / 'rig'
