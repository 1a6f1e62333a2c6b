"""The calibration a recorded session is processed with (see ``resolve_calibration``)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from stereofas_ros.bag import BagPlayback
from stereofas_ros.camera import (
    RIG_FILES,
    CameraModel,
    Extrinsics,
    Projector,
    default_rig_dir,
    extrinsics_from_transform,
    load_camera_model,
    load_extrinsics,
    load_projector,
    save_extrinsics,
    save_projector,
)
from stereofas_ros.contract import (
    CALIBRATION_DIR,
    EXTRINSICS_TOPIC,
    TRANSFORM,
)
from stereofas_ros.depth import load_reference_png
from stereofas_ros.errors import BagError, CalibrationError, StereofasError
from stereofas_ros.offline.messages import decode
from stereofas_ros.session import (
    SessionWriter,
)


@dataclass
class OfflineCalibration:
    """What a frame is computed with.

    use_camera_info: True (the live nodes' way) takes each frame's camera_info; ``ir`` and
    ``rgb`` then only stand in for a missing one. False: ``ir`` and ``rgb`` (from a rig
    folder) are used, scaled to the image sizes. ``files``: the calibration files used
    (name in the output calibration folder -> source path); ``notes``: fallbacks taken.
    """

    projector: Projector
    reference: np.ndarray = field(repr=False)
    T_rgb_from_ir: Extrinsics | None
    ir: CameraModel | None = None
    rgb: CameraModel | None = None
    use_camera_info: bool = True
    source: str = ''
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _reference(proj: Projector, fallback_dir: Path | None, notes: list[str]) -> tuple[
        Projector, np.ndarray]:
    path = Path(proj.reference) if proj.reference else None
    if path is not None and path.is_file():
        return proj, load_reference_png(path)
    if fallback_dir is None:
        raise CalibrationError(f'expected the reference speckle image named by projector.yaml,'
                               f' got {"no file at " + str(path) if path else "none named"}')
    rig = load_projector(fallback_dir / RIG_FILES['projector'])
    if not rig.reference or not Path(rig.reference).is_file():
        raise CalibrationError(f'expected a reference image in the rig {fallback_dir}, got'
                               ' none')
    notes.append(f'the session has no reference image ({path or "none named"}): using the'
                 f' one of {fallback_dir}')
    return replace(proj, reference=rig.reference), load_reference_png(rig.reference)


def resolve_calibration(session_dir: Path | None, calibration_dir: str | os.PathLike[str] |
                        None = None, bag_extrinsics: Extrinsics | None = None
                        ) -> OfflineCalibration:
    """The calibration to process a session with (see the module docstring)."""
    notes: list[str] = []
    files: dict[str, Path] = {}
    if calibration_dir is not None:
        d = Path(calibration_dir)
        if not d.is_dir():
            raise CalibrationError(f'expected a calibration (rig) folder, got no folder at {d}')
        ir = load_camera_model(d / RIG_FILES['ir'])
        rgb = load_camera_model(d / RIG_FILES['rgb'])
        ext = load_extrinsics(d / RIG_FILES['extrinsics'])
        proj, ref = _reference(load_projector(d / RIG_FILES['projector']), None, notes)
        files.update({RIG_FILES['ir']: d / RIG_FILES['ir'], RIG_FILES['rgb']: d / RIG_FILES['rgb'],
                      RIG_FILES['extrinsics']: d / RIG_FILES['extrinsics']})
        return OfflineCalibration(proj, ref, ext, ir, rgb, False, f'the rig folder {d}', files,
                                  notes)
    rig_dir = default_rig_dir()
    cal = session_dir / CALIBRATION_DIR if session_dir is not None else None
    if cal is None or not cal.is_dir():
        notes.append(f'no session calibration folder{f" at {cal}" if cal else ""}: using the'
                     f' shipped rig {rig_dir} for what the bag does not hold')
        cal = None
    source = []

    def pick(name: str) -> Path | None:
        if cal is not None and (cal / name).is_file():
            return cal / name
        return None

    found: dict[str, CameraModel] = {}
    for key in ('ir', 'rgb'):
        p = pick(RIG_FILES[key])
        if p is not None:
            files[RIG_FILES[key]] = p
            found[key] = load_camera_model(p)
    ir = found.get('ir') or load_camera_model(rig_dir / RIG_FILES['ir'])
    rgb = found.get('rgb') or load_camera_model(rig_dir / RIG_FILES['rgb'])
    ext_path = pick(RIG_FILES['extrinsics'])
    if ext_path is not None:
        ext = load_extrinsics(ext_path)
        files[RIG_FILES['extrinsics']] = ext_path
        source.append(f'extrinsics {ext_path}')
        if bag_extrinsics is not None and not (
                np.allclose(ext.R, bag_extrinsics.R, atol=1e-9)
                and np.allclose(ext.t, bag_extrinsics.t, atol=1e-9)):
            notes.append(f"the bag's {EXTRINSICS_TOPIC} differs from {ext_path}: using the"
                         ' file (pass --calibration to choose another)')
    elif bag_extrinsics is not None:
        ext = bag_extrinsics
        source.append(f"extrinsics from the bag's {EXTRINSICS_TOPIC} topic")
    else:
        ext = load_extrinsics(rig_dir / RIG_FILES['extrinsics'])
        files[RIG_FILES['extrinsics']] = rig_dir / RIG_FILES['extrinsics']
        notes.append(f'no extrinsics in the session or the bag: using {rig_dir}')
        source.append(f'extrinsics {rig_dir / RIG_FILES["extrinsics"]}')
    proj_path = pick(RIG_FILES['projector']) or rig_dir / RIG_FILES['projector']
    if cal is not None and proj_path.parent != cal:
        notes.append(f'no projector.yaml in {cal}: using {proj_path}')
    proj, ref = _reference(load_projector(proj_path), rig_dir, notes)
    source.append(f'projector {proj_path}, reference {proj.reference}')
    return OfflineCalibration(proj, ref, ext, ir, rgb, True,
                              'camera_info of each frame; ' + '; '.join(source), files, notes)


def write_calibration(cal: OfflineCalibration, session: SessionWriter) -> list[Path]:
    """The calibration used, self-contained, into the session's ``calibration/`` (0700,
    files 0600): camera YAMLs, extrinsics.yaml, projector.yaml naming the reference PNG
    beside it."""
    with tempfile.TemporaryDirectory(prefix='stereofas_cal_') as tmp:
        t = Path(tmp)
        srcs = [p for name, p in cal.files.items() if name in (RIG_FILES['ir'], RIG_FILES['rgb'])]
        if cal.T_rgb_from_ir is not None:
            srcs.append(save_extrinsics(t / RIG_FILES['extrinsics'], cal.T_rgb_from_ir))
        ref = Path(cal.projector.reference)
        srcs.append(save_projector(t / RIG_FILES['projector'],
                                   replace(cal.projector, reference=ref.name)))
        srcs.append(ref)
        return session.copy_calibration(srcs)


def read_extrinsics_topic(bag: BagPlayback, topics: Mapping[str, str]) -> Extrinsics | None:
    """The first message of the bag's extrinsics topic (None: no such topic)."""
    name = topics.get(EXTRINSICS_TOPIC)
    if name is None:
        return None
    for _, _, raw in bag.messages([name]):
        try:
            return extrinsics_from_transform(decode(raw, TRANSFORM))
        except StereofasError as exc:
            raise CalibrationError(f'{bag.path}: {name}: {exc}') from None
        except Exception as exc:  # noqa: BLE001 - undecodable CDR
            raise BagError(f'{bag.path}: {name}: expected a TransformStamped, got:'
                           f' {type(exc).__name__}: {exc}') from None
    return None
