"""Recording sessions from a node: the recorder's parameters (output folder, session
metadata, calibration files), declared once for session_recorder and the one-process
acquisition, and the start of a session through SessionWriter (nothing half open after a
failure)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from typing import Any

from stereofas_ros.bag import OUTAGE_PERIODS, BagWriter
from stereofas_ros.camera import RIG_FILES, default_rig_dir, load_projector
from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.params import Param
from stereofas_ros.session import AttackType, SessionMetadata, SessionWriter, field_error

METADATA = ('subject_id', 'attack_type', 'pai_id', 'lighting', 'distance_m', 'operator',
            'notes')


RECORDING_SPECS = [
    Param('output_dir', 'sessions', 'folder that receives one folder per session'),
    Param('autostart', False, 'start a session at launch', read_only=True),
    Param('subject_id', 'anonymous', 'subject identifier (letters, digits, . _ -)',
          check=partial(field_error, 'subject_id'), keep_bad=True),
    Param('attack_type', 'live', 'presentation', choices=tuple(a.value for a in AttackType),
          keep_bad=True),
    Param('pai_id', '', 'presentation attack instrument id', check=partial(field_error, 'pai_id'),
          keep_bad=True),
    Param('lighting', '', 'lighting conditions', check=partial(field_error, 'lighting'),
          keep_bad=True),
    Param('distance_m', 0.0, 'subject distance (m, 0: unknown)', range=(0.0, 10.0)),
    Param('operator', '', 'who recorded the session', check=partial(field_error, 'operator'),
          keep_bad=True),
    Param('notes', '', 'free text', check=partial(field_error, 'notes'), keep_bad=True),
    Param('calibration.files', [''], 'more calibration files to copy (e.g. camera_info YAMLs)'),
]
RIG_DIR_SPEC = Param('calibration.rig_dir', '', 'rig folder whose files are copied into the'
                     ' session; empty: the shipped default')
OUTAGE_SPEC = Param('outage.periods', float(OUTAGE_PERIODS), 'a topic silent for more than this'
                    " many of its publisher's periods is an outage (a publisher restart when"
                    ' another one goes on), kept in session.yaml', read_only=True,
                    range=(2.0, 1000.0))
NO_OUTAGE = {'outages': 0, 'missed': 0, 'outage_s': 0.0}  # a topic's figures without one


def session_metadata(p: Mapping[str, Any]) -> SessionMetadata:
    """The session metadata from the recorder parameters (SessionError when invalid)."""
    return SessionMetadata.create(**{k: p[k] for k in METADATA})


def calibration_files(p: Mapping[str, Any]) -> list[Path]:
    """The rig's files, the reference PNG its projector YAML names, and any extras."""
    rig = Path(p['calibration.rig_dir'] or default_rig_dir())
    files = [rig / f for f in RIG_FILES.values()]
    try:
        reference = load_projector(rig / RIG_FILES['projector']).reference
    except StereofasError:
        reference = ''
    if reference:
        files.append(Path(reference))
    return files + [Path(f).expanduser() for f in p['calibration.files'] if f]


def session_summary(folder: Path, topics: Mapping[str, Mapping[str, Any]]) -> str:
    """What recorder/stop answers: the total, then per topic its count and drops."""
    lines = [f'{t}: {v["count"]} messages, {v["dropped"]} dropped'
             for t, v in sorted(topics.items())]
    total = sum(v['count'] for v in topics.values())
    return f'recorded {total} messages into {folder}\n' + '\n'.join(lines)


def stop_section(reason: str | None) -> dict[str, Any]:
    """The session.yaml section of a recording that ended by itself (a write failed)."""
    return {'stop_reason': reason} if reason else {}


def open_session(p: Mapping[str, Any],
                 pipeline: Callable[[SessionWriter], Any] | None = None
                 ) -> tuple[SessionWriter, BagWriter]:
    """A new session folder with the calibration copied, the stage parameters recorded
    (``pipeline(writer)``), session.yaml written (so that a crash still leaves the metadata
    beside the bag) and the bag open. On any failure everything it created is removed and
    StereofasError / OSError is raised."""
    writer = SessionWriter.new_session(p['output_dir'], session_metadata(p))
    try:
        writer.copy_calibration(calibration_files(p))
        if pipeline is not None:
            pipeline(writer)
        writer.write_yaml()
        return writer, writer.open_bag()
    except BaseException:
        writer.abort()
        raise
