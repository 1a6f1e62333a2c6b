"""``FASDataset``: the frames of a built data set (or of one split of a protocol) as numpy
arrays and labels. Torch-free; ``len`` and indexing make it a PyTorch ``Dataset`` as it is
(``torch.utils.data.DataLoader(FASDataset(...))`` collates the arrays into tensors)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stereofas_ros.dataset.layout import MANIFEST_PARQUET, PROTOCOLS_DIR, SPLITS
from stereofas_ros.dataset.manifest import read_csv, read_parquet
from stereofas_ros.dataset.split import GRANDTEST, LIVE
from stereofas_ros.errors import StereofasError

MODALITIES = ('rgb', 'ir', 'depth', 'rgbi')


def read_image(path: Path, modality: str) -> np.ndarray:
    """A data set's PNG as stored, colour ones in R, G, B(, A) order."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise StereofasError(f'expected a readable {modality} image at {path}, got none')
    if modality == 'rgb':
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if modality == 'rgbi':
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    return img


class FASDataset:
    """Frames of the data set at ``root``.

    split: 'train', 'dev' or 'test' of ``protocol`` (``protocols/<protocol>/<split>.csv``),
    or 'all' (the manifest). modalities: any of rgb ((H, W, 3) uint8 RGB), ir ((H, W) uint8
    or uint16), depth ((H, W) uint16 mm, 0 = invalid), rgbi ((H, W, 4) uint8), registered to
    the RGB camera. crops: the face crops instead (rgb, ir, depth; only frames with a face).
    An item is a dict: each modality's array, ``label`` (1 live / bona fide, 0 attack),
    ``attack_type``, ``subject_id``, ``session``, ``frame``; ``transform`` maps it first.
    """

    def __init__(self, root: str | os.PathLike[str], split: str = 'train',
                 modalities: Sequence[str] = ('rgb', 'ir', 'depth'), *,
                 protocol: str = GRANDTEST, crops: bool = False,
                 transform: Callable[[dict[str, Any]], Any] | None = None) -> None:
        self.root = Path(root)
        bad = [m for m in modalities if m not in MODALITIES or (crops and m == 'rgbi')]
        if bad or not modalities:
            raise StereofasError(f'expected modalities among {MODALITIES} (no rgbi crop), got'
                                 f' {tuple(modalities)}')
        if split == 'all':
            table = read_parquet(self.root / MANIFEST_PARQUET)
        elif split in SPLITS:
            path = self.root / PROTOCOLS_DIR / protocol / f'{split}.csv'
            if not path.is_file():
                raise StereofasError(f'expected {path} (`stereofas dataset split`), got none')
            table = read_csv(path)
        else:
            raise StereofasError(f'expected split all, {", ".join(SPLITS)}, got {split!r}')
        self.modalities = tuple(modalities)
        self.crops = crops
        self.transform = transform
        cols = [f'crop_{m}' if crops else m for m in self.modalities]
        self.rows = [r for r in table.to_pylist() if all(r[c] for c in cols)]
        self._cols = dict(zip(self.modalities, cols, strict=True))

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def labels(self) -> np.ndarray:
        """(N,) int64: 1 live, 0 attack."""
        return np.array([int(r['attack_type'] == LIVE) for r in self.rows], np.int64)

    def __getitem__(self, index: int) -> Any:
        if not -len(self) <= index < len(self):
            raise IndexError(f'expected an index below {len(self)}, got {index}')
        r = self.rows[index]
        item: dict[str, Any] = {m: read_image(self.root / r[c], m)
                                for m, c in self._cols.items()}
        item.update(label=int(r['attack_type'] == LIVE), attack_type=r['attack_type'],
                    subject_id=r['subject_id'], session=r['session'], frame=r['frame'])
        return self.transform(item) if self.transform is not None else item
