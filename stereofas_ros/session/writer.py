"""SessionWriter: the one owner of a session folder on disk.

A session folder holds ``bag/`` (rosbag2, MCAP), ``calibration/`` (the calibration in use)
and ``session.yaml`` (the metadata and what is known of the recording). The recorder, the
one-process acquisition, ``stereofas process`` and ``stereofas export`` all write sessions
through this class, so the layout and the ``session.yaml`` schema exist once:

    format, metadata            (session_file.session_to_dict)
    started, stopped            UTC times
    bag                         the bag folder's name
    topics                      per topic: type, count, dropped, first_ns, last_ns
    calibration                 the copied files, relative to the session folder
    pipeline                    the stage parameters that ran: version, depth, align
    ...                         what a tool adds (processed, export)

Anything a failed start created is removed again (:meth:`abort`), so a failure never leaves
a half-open session behind.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from stereofas_ros import __version__
from stereofas_ros.bag import BagWriter
from stereofas_ros.contract import BAG_DIR, CALIBRATION_DIR, SESSION_KEY, SESSION_YAML
from stereofas_ros.errors import SessionError
from stereofas_ros.files import mkdir_private
from stereofas_ros.session.calibration_copy import copy_calibration
from stereofas_ros.session.folder import create_session_dir
from stereofas_ros.session.metadata import SessionMetadata
from stereofas_ros.session.session_file import write_session_yaml


def pipeline_section(params: Mapping[str, Any], source: str) -> dict[str, Any]:
    """The ``pipeline`` section of session.yaml: the package version, where the parameters
    came from, and the stages' parameters (``PipelineParams.to_dict()``)."""
    return {'version': __version__, 'source': source, **params}


class SessionWriter:
    """One session folder being written (see the module docstring).

    Create it with :meth:`new_session` (a fresh ``<UTC>_<subject>`` folder, the recorder),
    :meth:`beside_bag` (the folder of a new bag path, ``stereofas process``) or
    :meth:`in_folder` (a given folder, ``stereofas export``). ``metadata`` None writes no
    session.yaml (a bag recorded without a session).
    """

    def __init__(self, folder: Path, metadata: SessionMetadata | None,
                 created: list[Path]) -> None:
        self.folder = folder
        self.metadata = metadata
        self.sections: dict[str, Any] = {}
        self.bag: BagWriter | None = None
        self.calibration: list[Path] = []
        self._created = created  # what abort() removes, outermost first

    # -- opening --------------------------------------------------------------------------

    @classmethod
    def new_session(cls, output_dir: str | os.PathLike[str], metadata: SessionMetadata,
                    started: datetime | None = None) -> SessionWriter:
        started = started or datetime.now(timezone.utc)
        folder = create_session_dir(output_dir, metadata, started)
        writer = cls(folder, metadata, [folder])
        writer.sections['started'] = started
        return writer

    @classmethod
    def beside_bag(cls, bag_path: str | os.PathLike[str],
                   metadata: SessionMetadata | None) -> SessionWriter:
        """The session of a new bag at ``bag_path``: its parent folder (created with missing
        parents, 0700) holds session.yaml and calibration/, which must not exist yet."""
        bag = Path(bag_path)
        if bag.exists() or bag.is_symlink():
            raise SessionError(f'expected a new output bag path, got existing {bag} (never'
                               ' overwritten)')
        parent = bag.parent
        for p in (parent / SESSION_YAML, parent / CALIBRATION_DIR):
            if (p.exists() or p.is_symlink()) and (metadata is not None
                                                    or p.name == CALIBRATION_DIR):
                raise SessionError(
                    f'expected no {p.name} in {parent} (the session files go beside the new'
                    f' bag), got an existing {p}; give OUT_BAG as NEW_FOLDER/bag')
        created = _make_folders(parent)
        writer = cls(parent, metadata, created)
        writer._bag_name = bag.name
        return writer

    @classmethod
    def in_folder(cls, folder: str | os.PathLike[str], metadata: SessionMetadata | None,
                  subfolders: Iterable[str] = ()) -> SessionWriter:
        """A given folder (and ``subfolders`` in it), created 0700 where missing."""
        out = Path(folder)
        created = _make_folders(out)
        for name in subfolders:
            created += _make_folders(out / name)
        return cls(out, metadata, created)

    _bag_name = BAG_DIR

    # -- contents -------------------------------------------------------------------------

    def open_bag(self, **writer_options: Any) -> BagWriter:
        """The session's bag (a new rosbag2 folder), with the metadata in its custom data."""
        if self.bag is not None:
            raise SessionError(f'expected one bag per session, got a second for {self.folder}')
        path = self.folder / self._bag_name
        self._created.append(path)
        self.bag = BagWriter(path, **writer_options)
        if self.metadata is not None:
            self.bag.set_custom_data(SESSION_KEY, self.metadata.to_yaml())
        self.sections['bag'] = self._bag_name
        return self.bag

    def copy_calibration(self, files: Iterable[str | os.PathLike[str]]) -> list[Path]:
        """Copy calibration files into ``calibration/`` (a second call adds to them)."""
        dest = self.folder / CALIBRATION_DIR
        if not dest.exists():
            self._created.append(dest)
        self.calibration += copy_calibration(files, self.folder)
        self.sections['calibration'] = [str(p.relative_to(self.folder))
                                        for p in self.calibration]
        return self.calibration

    def set_pipeline(self, params: Mapping[str, Any], source: str) -> None:
        """Record the stage parameters that ran (``PipelineParams.to_dict()``)."""
        self.sections['pipeline'] = pipeline_section(params, source)

    def update(self, **sections: Any) -> None:
        """Set session.yaml sections (plain data, datetimes, paths)."""
        self.sections.update(sections)

    def write_yaml(self) -> Path | None:
        """Write session.yaml now (0600, atomic); None when there is no metadata."""
        if self.metadata is None:
            return None
        path = self.folder / SESSION_YAML
        if not path.exists():
            self._created.append(path)
        return write_session_yaml(self.folder, self.metadata, self._ordered())

    def _ordered(self) -> dict[str, Any]:
        order = ('started', 'stopped', 'bag', 'topics', 'calibration', 'pipeline')
        out = {k: self.sections[k] for k in order if k in self.sections}
        if 'started' in out:
            out.setdefault('stopped', None)
            out.setdefault('topics', {})
        out.update({k: v for k, v in self.sections.items() if k not in out})
        return out

    # -- closing --------------------------------------------------------------------------

    def finish(self, topics: Mapping[str, Any] | None = None, *, stopped: bool = True,
               **sections: Any) -> Path | None:
        """Close the bag and write the final session.yaml; ``stopped``: set the stop time now
        (a recording; a tool that rewrites a session keeps the recorded one)."""
        if self.bag is not None:
            self.bag.close()
        if stopped:
            self.sections['stopped'] = datetime.now(timezone.utc)
        if topics is not None:
            self.sections['topics'] = dict(topics)
        self.sections.update(sections)
        return self.write_yaml()

    def abort(self) -> None:
        """Close the bag and remove everything this writer created (a failed start or run)."""
        if self.bag is not None:
            try:
                self.bag.close()
            except Exception:  # noqa: BLE001 - removing it anyway
                pass
        for p in self._created:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            elif p.exists() or p.is_symlink():
                p.unlink()


def _make_folders(path: Path) -> list[Path]:
    """Create ``path`` and its missing parents, 0700; returns the created ones, outermost
    first (none: it existed). A file in the way raises SessionError."""
    missing = [p for p in (path, *path.parents) if not p.exists()]
    try:
        for p in reversed(missing):
            mkdir_private(p)
    except OSError as exc:
        for p in missing:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
        raise SessionError(f'expected to create the folder {path}, got: {exc}') from None
    if not path.is_dir():
        raise SessionError(f'expected a folder at {path}, got a file')
    return list(reversed(missing))[:1]
