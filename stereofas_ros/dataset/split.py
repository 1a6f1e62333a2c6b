"""Protocols: train / dev / test splits of a data set's manifest with no subject in two
splits (as CASIA-SURF, WMCA and OULU-NPU do), each attack type in every split where the
subjects allow; and leave-one-attack-type-out protocols (unseen attacks, as WMCA's LOO)."""

from __future__ import annotations

import os
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import yaml

from stereofas_ros.contract import FILE_MODE
from stereofas_ros.dataset.layout import MANIFEST_PARQUET, PROTOCOLS_DIR, SPLITS
from stereofas_ros.dataset.manifest import read_parquet, write_csv
from stereofas_ros.errors import ConfigError, StereofasError
from stereofas_ros.files import atomic_write_text, makedirs_private

LIVE = 'live'
GRANDTEST = 'grandtest'


@dataclass(frozen=True)
class SubjectSplit:
    """Subjects per split (sorted), from :func:`split_subjects`."""

    train: tuple[str, ...]
    dev: tuple[str, ...]
    test: tuple[str, ...]

    def of(self, split: str) -> tuple[str, ...]:
        return tuple(getattr(self, split))

    def split_of(self) -> dict[str, str]:
        return {s: name for name in SPLITS for s in self.of(name)}


def parse_ratios(text: str) -> tuple[float, float, float]:
    """``'0.6,0.2,0.2'`` -> three fractions >= 0 that sum to 1."""
    try:
        values = tuple(float(v) for v in text.split(','))
    except ValueError:
        values = ()
    if len(values) != 3 or min(values) < 0 or abs(sum(values) - 1.0) > 1e-6:
        raise ConfigError(f'expected three ratios >= 0 summing to 1 (train,dev,test), got'
                          f' {text!r}')
    return values[0], values[1], values[2]


def split_sizes(n: int, ratios: Sequence[float]) -> list[int]:
    """Subjects per split: largest remainders of ``n * ratio``; every split with a ratio > 0
    gets at least one subject where ``n`` allows."""
    raw = [n * r for r in ratios]
    sizes = [int(v) for v in raw]
    order = sorted(range(len(raw)), key=lambda i: (-(raw[i] - sizes[i]), i))
    for i in order[:n - sum(sizes)]:
        sizes[i] += 1
    for i, r in enumerate(ratios):
        donor = max(range(len(sizes)), key=lambda j: (sizes[j], -j))
        if r > 0 and sizes[i] == 0 and sizes[donor] > 1:
            sizes[donor] -= 1
            sizes[i] += 1
    return sizes


def split_subjects(attacks_of: Mapping[str, set[str]], ratios: Sequence[float], seed: int
                   ) -> SubjectSplit:
    """Subjects into train / dev / test by ``ratios``, deterministic for ``seed``.

    Stratified: attack types, rarest first, are given to a split that has none of them yet
    (while it has room) by one of their subjects, in the seed's shuffled order; the other
    subjects then fill the room left, in that order."""
    subjects = sorted(attacks_of)
    random.Random(seed).shuffle(subjects)
    room = dict(zip(SPLITS, split_sizes(len(subjects), ratios), strict=True))
    where: dict[str, str] = {}
    types = sorted({a for s in subjects for a in attacks_of[s]},
                   key=lambda a: (sum(a in attacks_of[s] for s in subjects), a))
    for attack in types:
        for split in SPLITS:
            if room[split] == 0 or any(where.get(s) == split and attack in attacks_of[s]
                                       for s in subjects):
                continue
            free = [s for s in subjects if s not in where and attack in attacks_of[s]]
            if free:
                where[free[0]] = split
                room[split] -= 1
    for s in subjects:
        if s not in where:
            split = max(SPLITS, key=lambda name: (room[name], -SPLITS.index(name)))
            where[s] = split
            room[split] -= 1
    return SubjectSplit(*(tuple(sorted(s for s in subjects if where[s] == name))
                          for name in SPLITS))


def _attacks_of(table: pa.Table) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for subject, attack in zip(table.column('subject_id').to_pylist(),
                               table.column('attack_type').to_pylist(), strict=True):
        out.setdefault(subject, set()).add(attack)
    return out


def _rows(table: pa.Table, subjects: Sequence[str], attacks: set[str] | None = None
          ) -> pa.Table:
    import pyarrow.compute as pc

    mask = pc.is_in(table.column('subject_id'), value_set=pa.array(list(subjects), pa.string()))
    if attacks is not None:
        mask = pc.and_(mask, pc.is_in(table.column('attack_type'),
                                      value_set=pa.array(sorted(attacks), pa.string())))
    return table.filter(mask)


def _counts(table: pa.Table) -> dict[str, int]:
    out: dict[str, int] = {}
    for a in table.column('attack_type').to_pylist():
        out[a] = out.get(a, 0) + 1
    return dict(sorted(out.items()))


def write_protocols(out: str | os.PathLike[str], ratios: Sequence[float], seed: int,
                    by: str = 'subject', name: str = GRANDTEST
                    ) -> list[Path]:
    """``OUT/protocols/<name>/{train,dev,test}.csv`` (manifest rows) and ``protocol.yaml``
    for the subject-disjoint split, and ``loo_<attack>`` for every attack type (train and
    dev without it, test: live and that attack only). Returns the protocol folders."""
    if by != 'subject':
        raise ConfigError(f'expected --by subject, got {by!r}')
    root = Path(out)
    if not (root / MANIFEST_PARQUET).is_file():
        raise StereofasError(f'expected a data set built by `stereofas dataset build` at'
                             f' {root}, got no {MANIFEST_PARQUET}')
    table = read_parquet(root / MANIFEST_PARQUET)
    attacks_of = _attacks_of(table)
    if len(attacks_of) < 2:
        raise StereofasError(f'expected at least 2 subjects to split, got {len(attacks_of)}')
    split = split_subjects(attacks_of, ratios, seed)
    every = set(table.column('attack_type').to_pylist())
    plans: dict[str, dict[str, set[str] | None]] = {
        name: dict.fromkeys(SPLITS, None)}
    for attack in sorted(every - {LIVE}):
        seen = every - {attack}
        plans[f'loo_{attack}'] = {'train': seen, 'dev': seen, 'test': {LIVE, attack}}
    folders = []
    for proto, attacks in plans.items():
        folder = root / PROTOCOLS_DIR / proto
        makedirs_private(folder)
        summary: dict[str, Any] = {'protocol': proto, 'by': by, 'seed': seed,
                                   'ratios': list(ratios)}
        for s in SPLITS:
            only = attacks[s]
            rows = _rows(table, split.of(s), only)
            write_csv(rows, folder / f'{s}.csv')
            summary[s] = {'subjects': list(split.of(s)), 'frames': rows.num_rows,
                          'attack_types': sorted(only) if only is not None else 'all',
                          'frames_per_attack_type': _counts(rows)}
        atomic_write_text(folder / 'protocol.yaml', yaml.safe_dump(summary, sort_keys=False),
                          mode=FILE_MODE, backup=False)
        folders.append(folder)
    return folders
