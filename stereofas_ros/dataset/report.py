"""``OUT/report.html`` and its matplotlib charts: what a data set holds (sessions and frames
per attack type, subject and split), its quality figures, and a contact sheet of one frame per
session. Static files: open report.html in a browser, no server."""

from __future__ import annotations

import csv
import html
import os
from collections import Counter
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from stereofas_ros.contract import FILE_MODE
from stereofas_ros.dataset.layout import (
    CHARTS_DIR,
    DATASET_YAML,
    MANIFEST_PARQUET,
    PROTOCOLS_DIR,
    REPORT_HTML,
    SESSIONS_CSV,
    SPLITS,
)
from stereofas_ros.dataset.manifest import read_csv, read_parquet
from stereofas_ros.dataset.split import GRANDTEST
from stereofas_ros.errors import StereofasError
from stereofas_ros.files import atomic_write_text, makedirs_private

HISTOGRAMS = ('sharpness', 'rgb_mean', 'ir_mean', 'ir_saturated', 'face_distance_m',
              'depth_valid')
CONTACT_SHEET_SESSIONS = 40  # rows of the contact sheet at most
TILE = (160, 120)  # px, one image of the contact sheet


def _plt() -> Any:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    makedirs_private(path.parent)
    fig.savefig(path, dpi=90, bbox_inches='tight')
    _plt().close(fig)
    os.chmod(path, FILE_MODE)
    return path


def _bars(counts: dict[str, dict[str, int]], title: str, path: Path) -> Path:
    """Grouped bars: outer key on the x axis, one bar per inner key."""
    plt = _plt()
    xs = sorted(counts)
    groups = sorted({k for v in counts.values() for k in v})
    fig, ax = plt.subplots(figsize=(max(4.0, 0.6 * len(xs) * max(1, len(groups))), 3.2))
    width = 0.8 / max(1, len(groups))
    for j, g in enumerate(groups):
        ax.bar([i + j * width for i in range(len(xs))], [counts[x].get(g, 0) for x in xs],
               width, label=g)
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(xs))], xs, rotation=30, ha='right')
    ax.set_title(title)
    if len(groups) > 1:
        ax.legend(fontsize='small')
    return _save(fig, path)


def _histograms(rows: list[dict[str, Any]], path: Path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(10, 5.5))
    for ax, key in zip(axes.flat, HISTOGRAMS, strict=True):
        values = [r[key] for r in rows if r[key] is not None and np.isfinite(r[key])]
        ax.hist(values, bins=30, color='tab:blue')
        ax.set_title(f'{key} ({len(values)} frames with a face)', fontsize='small')
    fig.tight_layout()
    return _save(fig, path)


def _tile(path: Path, depth: bool = False) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if img is None:
        return np.zeros((TILE[1], TILE[0], 3), np.uint8)
    if depth:
        from stereofas_ros.offline import colorize_depth, depth_range_mm

        img = colorize_depth(img, *depth_range_mm(img))
    elif img.ndim == 2:
        img = cv2.cvtColor((img >> 2).astype(np.uint8) if img.dtype == np.uint16 else img,
                           cv2.COLOR_GRAY2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    h, w = img.shape[:2]
    s = min(TILE[0] / w, TILE[1] / h)
    small = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))),
                       interpolation=cv2.INTER_AREA)
    out = np.zeros((TILE[1], TILE[0], 3), np.uint8)
    y, x = (TILE[1] - small.shape[0]) // 2, (TILE[0] - small.shape[1]) // 2
    out[y:y + small.shape[0], x:x + small.shape[1]] = small
    return out


def _contact_sheet(root: Path, rows: list[dict[str, Any]], path: Path) -> Path:
    """One frame per session (its middle one): RGB, IR, depth (aligned), the RGB crop."""
    plt = _plt()
    by_session: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_session.setdefault(r['session'], []).append(r)
    names = sorted(by_session)[:CONTACT_SHEET_SESSIONS]
    fig, axes = plt.subplots(max(1, len(names)), 4, figsize=(8, 1.6 * max(1, len(names))),
                             squeeze=False)
    for i, name in enumerate(names):
        frames = by_session[name]
        r = frames[len(frames) // 2]
        tiles = [_tile(root / r['rgb']), _tile(root / r['ir']),
                 _tile(root / r['depth'], depth=True),
                 _tile(root / r['crop_rgb']) if r['crop_rgb'] else _tile(Path('-'))]
        for j, (ax, t) in enumerate(zip(axes[i], tiles, strict=True)):
            ax.imshow(t)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(('RGB', 'IR (aligned)', 'depth (aligned)', 'face crop')[j],
                             fontsize='small')
        axes[i][0].set_ylabel(f'{name}\n{r["attack_type"]}, {r["subject_id"]}',
                              fontsize='x-small', rotation=0, ha='right', va='center')
    fig.tight_layout()
    return _save(fig, path)


def _esc(value: Any) -> str:
    return html.escape(str(value))


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = ''.join(f'<th>{html.escape(str(h))}</th>' for h in header)
    body = ''.join('<tr>' + ''.join(f'<td>{html.escape(str(c))}</td>' for c in r) + '</tr>'
                   for r in rows)
    return f'<table><tr>{head}</tr>{body}</table>'


def write_report(out: str | os.PathLike[str]) -> Path:
    """OUT/report.html and OUT/charts/*.png from the manifest, sessions.csv and the
    grandtest protocol when there is one."""
    root = Path(out)
    if not (root / MANIFEST_PARQUET).is_file():
        raise StereofasError(f'expected a data set at {root}, got no {MANIFEST_PARQUET}')
    rows = read_parquet(root / MANIFEST_PARQUET).to_pylist()
    charts = root / CHARTS_DIR
    sessions: list[dict[str, str]] = []
    if (root / SESSIONS_CSV).is_file():
        with open(root / SESSIONS_CSV, newline='') as f:
            sessions = list(csv.DictReader(f))
    info = yaml.safe_load((root / DATASET_YAML).read_text()) \
        if (root / DATASET_YAML).is_file() else {}
    ok_sessions = {r['session']: r['attack_type'] for r in rows}
    per_attack = {a: {'frames': n} for a, n in Counter(r['attack_type'] for r in rows).items()}
    for a, n in Counter(ok_sessions.values()).items():
        per_attack[a]['sessions'] = n
    made = [_bars(per_attack, 'sessions and frames per attack type', charts / 'attack.png')]
    per_subject = {s: dict(Counter(r['attack_type'] for r in rows if r['subject_id'] == s))
                   for s in {r['subject_id'] for r in rows}}
    made.append(_bars(per_subject, 'frames per subject and attack type',
                      charts / 'subjects.png'))
    proto = root / PROTOCOLS_DIR / GRANDTEST
    if all((proto / f'{s}.csv').is_file() for s in SPLITS):
        per_split = {s: dict(Counter(read_csv(proto / f'{s}.csv').column('attack_type')
                                     .to_pylist())) for s in SPLITS}
        made.append(_bars(per_split, f'frames per split ({GRANDTEST}) and attack type',
                          charts / 'splits.png'))
    made.append(_histograms(rows, charts / 'quality.png'))
    made.append(_contact_sheet(root, rows, charts / 'contact_sheet.png'))
    failed = [[s['session'], s['status']] for s in sessions if s['status'] != 'ok']
    parts = [
        '<!doctype html><html><head><meta charset="utf-8"><title>FAS data set</title>',
        '<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}'
        'td,th{border:1px solid #ccc;padding:2px 6px;font-size:small}</style></head><body>',
        f'<h1>FAS data set: {html.escape(str(root.resolve()))}</h1>',
        f'<p>{len(rows)} frames from {len(ok_sessions)} sessions of'
        f' {len(per_subject)} subjects; {len(failed)} session(s) failed. Built by'
        f' {_esc(info.get("tool", "?"))} {_esc(info.get("package_version", ""))}'
        f' at {_esc(info.get("time", "?"))}.</p>',
        _table(['attack type', 'sessions', 'frames'],
               [[a, v.get('sessions', 0), v['frames']] for a, v in sorted(per_attack.items())]),
        *(f'<h2>{p.stem.replace("_", " ")}</h2><img src="{CHARTS_DIR}/{p.name}" alt="{p.stem}">'
          for p in made),
        '<h2>sessions</h2>',
        _table(['session', 'status', 'frames', 'frames with a face', 'in the manifest'],
               [[s['session'], s['status'], s['frames'], s['face_frames'], s['kept_frames']]
                for s in sessions]),
        '</body></html>',
    ]
    return atomic_write_text(root / REPORT_HTML, '\n'.join(parts) + '\n', mode=FILE_MODE,
                             backup=False)
