"""The manifest: one row per frame of the data set, its columns and types, and its files."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa

from stereofas_ros.contract import FILE_MODE
from stereofas_ros.errors import ConfigError
from stereofas_ros.files import atomic_write_bytes
from stereofas_ros.quality import QUALITY_COLUMNS

IDENTITY_COLUMNS = ('session', 'subject_id', 'attack_type', 'pai_id', 'lighting',
                    'distance_m')
PATH_COLUMNS = ('rgb', 'ir', 'depth', 'rgbi', 'crop_rgb', 'crop_ir', 'crop_depth')
MANIFEST_COLUMNS = (*IDENTITY_COLUMNS, 'frame', 'stamp_ns', *PATH_COLUMNS, *QUALITY_COLUMNS)

_TYPES = {
    'distance_m': pa.float64(), 'frame': pa.int64(), 'stamp_ns': pa.int64(),
    'face_found': pa.bool_(), 'box_x': pa.int32(), 'box_y': pa.int32(), 'box_w': pa.int32(),
    'box_h': pa.int32(),
}
MANIFEST_SCHEMA = pa.schema([
    (c, _TYPES.get(c, pa.float64() if c in QUALITY_COLUMNS else pa.string()))
    for c in MANIFEST_COLUMNS])

# Figures that --min-quality may bound from below (higher is better).
MIN_QUALITY_KEYS = ('sharpness', 'rgb_mean', 'ir_mean', 'face_distance_m', 'depth_valid')


def manifest_table(rows: Iterable[Mapping[str, Any]]) -> pa.Table:
    """Rows (dicts with every MANIFEST_COLUMNS key) as a table of MANIFEST_SCHEMA."""
    return pa.Table.from_pylist([dict(r) for r in rows], schema=MANIFEST_SCHEMA)


def sort_manifest(table: pa.Table) -> pa.Table:
    return table.sort_by([('session', 'ascending'), ('frame', 'ascending')])


def write_parquet(table: pa.Table, path: Path) -> Path:
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return atomic_write_bytes(path, sink.getvalue().to_pybytes(), mode=FILE_MODE,
                              backup=False)


def read_parquet(path: str | os.PathLike[str]) -> pa.Table:
    import pyarrow.parquet as pq

    return pq.read_table(path, schema=MANIFEST_SCHEMA)


def write_csv(table: pa.Table, path: Path) -> Path:
    import pyarrow.csv as pcsv

    sink = pa.BufferOutputStream()
    pcsv.write_csv(table, sink)
    return atomic_write_bytes(path, sink.getvalue().to_pybytes(), mode=FILE_MODE,
                              backup=False)


def read_csv(path: str | os.PathLike[str]) -> pa.Table:
    """A manifest (or protocol) CSV with the manifest's types."""
    import pyarrow.csv as pcsv

    opts = pcsv.ConvertOptions(column_types=MANIFEST_SCHEMA, strings_can_be_null=False)
    return pcsv.read_csv(path, convert_options=opts).select(list(MANIFEST_COLUMNS))


def quality_filter(thresholds: Mapping[str, float]) -> Callable[[Mapping[str, Any]], bool]:
    """A row predicate: every figure named in ``thresholds`` at least its value (a frame
    without a face, or with a NaN figure, fails)."""
    for key in thresholds:
        if key not in MIN_QUALITY_KEYS:
            raise ConfigError(f'expected a --min-quality figure ({", ".join(MIN_QUALITY_KEYS)}),'
                              f' got {key!r}')

    def keep(row: Mapping[str, Any]) -> bool:
        return all(row[k] is not None and row[k] >= v for k, v in thresholds.items())

    return keep
