"""The parameters of the per-frame stages, declared once: the nodes map them to ROS
parameters, the recorder stores them in session.yaml, ``stereofas process`` reads them back.

- depth: :class:`~stereofas_ros.depth.MatcherConfig` (the speckle matcher);
- align: :class:`AlignParams` (D2C options and the IR bit depth of the RGBI image).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, TypeVar

from stereofas_ros.align import D2COptions
from stereofas_ros.contract import IR_BITS
from stereofas_ros.depth import MatcherConfig
from stereofas_ros.errors import ConfigError

T = TypeVar('T')


@dataclass(frozen=True)
class AlignParams:
    """The alignment stage's parameters.

    fill_upsampling_holes, hole_fill_max_area: see :class:`~stereofas_ros.align.D2COptions`.
    ir_bits: significant bits of a mono16 IR image (8..16), for the 8-bit IR channel of the
    RGBI image (a mono8 IR image is taken as it is).
    """

    fill_upsampling_holes: bool = True
    hole_fill_max_area: int = 0
    ir_bits: int = IR_BITS

    def validate(self) -> None:
        """Raise ConfigError ("expected X, got Y") on any bad value."""
        self.d2c_options().validate()
        if not (isinstance(self.ir_bits, int) and 8 <= self.ir_bits <= 16):
            raise ConfigError(f'expected ir_bits in [8, 16], got {self.ir_bits!r}')

    def d2c_options(self) -> D2COptions:
        return D2COptions(bool(self.fill_upsampling_holes), int(self.hole_fill_max_area))


#: One-line descriptions of each stage parameter (the nodes' parameter descriptions).
DESCRIPTIONS: dict[str, str] = {
    'block_size': 'matching window, odd px (5..31)',
    'min_disparity': 'smallest searched disparity, even px (negative: farther than z0)',
    'num_disparities': 'searched disparity range, a positive multiple of 32 px',
    'uniqueness_ratio': 'coarse SAD uniqueness margin, percent (0: off)',
    'texture_threshold': 'minimum local std of the prefiltered image, 8-bit DN',
    'speckle_window': 'regions smaller than this (px) that stand out are invalid (0: off)',
    'speckle_range': 'disparity step (px) that makes a region stand out',
    'lr_check': 'left-right (projector shadow) tolerance, px (-1: off)',
    'binocular_method': 'binocular matcher: sgbm (semi-global, both views checked) or speckle',
    'max_residual': 'largest accepted normalised matching residual (0..4)',
    'prefilter': 'normalize (local mean/std) or none',
    'min_depth_m': 'depth below this is invalid, m',
    'max_depth_m': 'depth above this is invalid, m',
    'subpixel': 'run the sub-pixel refinement',
    'threads': 'matcher worker threads (horizontal bands)',
    'fill_upsampling_holes': "RGB pixels inside a depth pixel's footprint take its value"
                             ' (only those no depth pixel hits directly)',
    'hole_fill_max_area': 'fill holes of missing depth up to this many pixels (0: off)',
    'ir_bits': 'significant bits of a mono16 IR image (for the 8-bit IR channel of RGBI)',
}


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str) -> T:
    """An instance of the dataclass ``cls`` from a mapping of its field names (missing
    ones keep their defaults); unknown names and bad values raise ConfigError naming
    ``where``."""
    names = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f'{where}: expected parameters among {sorted(names)}, got {unknown}')
    default = cls()
    values = {}
    for name, value in data.items():
        want = type(getattr(default, name))
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)  # an integer where a double is declared
        if not isinstance(value, want) or (want is int and isinstance(value, bool)):
            raise ConfigError(f'{where}: expected {name} of type {want.__name__}, got'
                              f' {value!r}')
        values[name] = value
    out = replace(default, **values)  # type: ignore[type-var]
    try:
        out.validate()  # type: ignore[attr-defined]
    except ConfigError as exc:
        raise ConfigError(f'{where}: {exc}') from None
    return out


@dataclass(frozen=True)
class PipelineParams:
    """Every stage's parameters: what ran live, what ``stereofas process`` runs again."""

    depth: MatcherConfig = field(default_factory=MatcherConfig)
    align: AlignParams = field(default_factory=AlignParams)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {'depth': asdict(self.depth), 'align': asdict(self.align)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = 'pipeline') -> PipelineParams:
        """From ``{'depth': {...}, 'align': {...}}``; a missing section keeps its defaults."""
        if not isinstance(data, Mapping):
            raise ConfigError(f'{where}: expected a mapping with depth and align, got {data!r}')
        unknown = sorted(set(data) - {'depth', 'align'})
        if unknown:
            raise ConfigError(f'{where}: expected the sections depth and align, got {unknown}')
        def section(name: str) -> Mapping[str, Any]:
            value = data.get(name) or {}
            if not isinstance(value, Mapping):
                raise ConfigError(f'{where}.{name}: expected a mapping, got {value!r}')
            return value

        return cls(from_mapping(MatcherConfig, section('depth'), f'{where}.depth'),
                   from_mapping(AlignParams, section('align'), f'{where}.align'))
