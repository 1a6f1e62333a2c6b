"""What one OpenCV stream is: where it comes from, its size, rate and pixel format."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

from stereofas_ros.errors import ConfigError

IR_FORMATS = ('auto', 'Y8', 'Y16', 'YUYV')


class Kind(enum.Enum):
    DEVICE = 'device'      # a V4L2 index ("0") or node ("/dev/video2"): may vanish, reopened
    VIDEO = 'video'        # a video file (its own timestamps); ends
    SEQUENCE = 'sequence'  # an image sequence, printf pattern "ir_%04d.png"; ends


def kind_of(spec: str) -> Kind:
    if spec.isdigit() or spec.startswith('/dev/'):
        return Kind.DEVICE
    return Kind.SEQUENCE if '%' in spec else Kind.VIDEO


@dataclass(frozen=True)
class StreamConfig:
    """One stream. ``fourcc`` (4 characters, '' = the device's default) asks a device for a
    pixel format; ``ir_format`` says how an IR stream's buffers are read (``auto``: by their
    dtype and shape; Y16 needs ``ir_bits``, the significant bits of its values); an IR
    stream is read with CAP_PROP_CONVERT_RGB off, so 16-bit and grey buffers stay as sent.
    ``fps``: a device's rate, and the time step of an image sequence."""

    name: str
    spec: str
    width: int
    height: int
    fps: float = 30.0
    fourcc: str = ''
    ir: bool = False
    ir_format: str = 'auto'
    ir_bits: int = 10

    @property
    def kind(self) -> Kind:
        return kind_of(self.spec)

    def validate(self) -> None:
        if not self.spec:
            raise ConfigError(f'expected a device, video or image sequence for {self.name},'
                              ' got none')
        if self.fourcc and len(self.fourcc) != 4:
            raise ConfigError(f'expected a 4-character fourcc for {self.name}, got'
                              f' {self.fourcc!r}')
        if self.ir_format not in IR_FORMATS:
            raise ConfigError(f'expected {self.name} format in {IR_FORMATS}, got'
                              f' {self.ir_format!r}')
        if not 1 <= self.ir_bits <= 16:
            raise ConfigError(f'expected 1..16 IR bits, got {self.ir_bits}')
        if self.kind is Kind.SEQUENCE:
            try:
                firsts = [self.spec % i for i in (0, 1)]
            except (TypeError, ValueError):
                raise ConfigError(f'expected a printf pattern such as ir_%04d.png for'
                                  f' {self.name}, got {self.spec!r}') from None
            if not any(Path(f).is_file() for f in firsts):
                raise ConfigError(f'expected the image sequence {self.spec} for {self.name},'
                                  f' got no {firsts[0]} nor {firsts[1]}')
        if self.kind is Kind.VIDEO and not Path(self.spec).is_file():
            raise ConfigError(f'expected a video file {self.spec} for {self.name}, got none'
                              ' (a device is an index or /dev/videoN)')
