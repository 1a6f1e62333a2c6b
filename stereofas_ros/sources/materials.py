"""What the synthetic camera's presentations are made of, and how they look in RGB and at
960 nm: live skin, paper print, screen replay, silicone mask, resin mask, and the wall behind.

960 nm values are reflectances relative to a white wall; each material carries the reason
for its numbers (:attr:`MaterialOptics.rationale`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class Material(enum.Enum):
    """Presentation (bona fide or attack instrument) in front of the camera."""

    LIVE = 'live'
    PRINT = 'print'
    REPLAY = 'replay'
    SILICONE_MASK = 'silicone_mask'
    RESIN_MASK = 'resin_mask'


@dataclass(frozen=True)
class MaterialOptics:
    """How a presentation looks in RGB and at 960 nm.

    rgb_gain: multiplies the face's skin albedo texture per channel. rgb_emission: light the
    surface emits itself (a screen), added in RGB only. nir: 960 nm reflectance of the base
    material. nir_features: how strongly dark facial features (brows, lashes, pupils) show at
    960 nm (melanin and carbon-black ink absorb there; colour dyes and screens do not).
    speckle_blur_px: sub-surface scattering spreads each laser dot (skin, silicone) and lowers
    the speckle contrast; hard surfaces keep sharp dots. flat: the instrument is a sheet.
    """

    rgb_gain: tuple[float, float, float]
    rgb_emission: float
    nir: float
    nir_features: float
    speckle_blur_px: float
    flat: bool
    rationale: str


MATERIALS: dict[Material, MaterialOptics] = {
    Material.LIVE: MaterialOptics(
        (1.0, 1.0, 1.0), 0.0, 0.55, 0.35, 0.9, False,
        'Skin reflects about 50-60 % at 960 nm (less than at 850 nm: water absorbs near'
        ' 970 nm); melanin in brows and lashes still absorbs; the dermis scatters light under'
        ' the surface, which blurs laser dots and lowers speckle contrast.',
    ),
    Material.PRINT: MaterialOptics(
        (0.92, 0.9, 0.88), 0.0, 0.80, 0.6, 0.2, True,
        'Office paper is bright at 960 nm (~80 %). Colour inks are nearly transparent there,'
        ' but the black (carbon) component of dark features absorbs, so they stay dark in IR'
        ' while skin tones vanish; the sheet is flat or gently curled; dots stay sharp.',
    ),
    Material.REPLAY: MaterialOptics(
        (0.75, 0.75, 0.8), 0.35, 0.12, 0.0, 0.0, True,
        'A phone or tablet screen emits visible light only (bright in RGB) and its glass,'
        ' polariser and black matrix reflect little at 960 nm (dark in IR, no facial'
        ' features there); the screen is flat and specular, so dots are sharp but dim.',
    ),
    Material.SILICONE_MASK: MaterialOptics(
        (0.97, 0.93, 0.92), 0.0, 0.68, 0.15, 0.6, False,
        'Pigmented silicone is a little brighter than skin at 960 nm and translucent, so it'
        ' also blurs dots (less than skin); painted features are weak in IR; face-shaped.',
    ),
    Material.RESIN_MASK: MaterialOptics(
        (0.95, 0.9, 0.85), 0.0, 0.38, 0.1, 0.0, False,
        'Painted hard resin reflects less at 960 nm than skin and has no sub-surface'
        ' scattering: sharp, high-contrast dots on a face-shaped but rigid surface.',
    ),
}

# The wall: RGB albedo and 960 nm reflectance of the background behind a presentation, and
# the (white) wall of scene='plane' and of the reference image.
BACKGROUND_RGB = np.array([0.35, 0.38, 0.42], np.float32)
BACKGROUND_NIR = 0.45
WALL_ALBEDO = 0.8
