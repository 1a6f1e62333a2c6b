"""Small recordings in the Orbbec SDK v2 layout (a ROS1 bag v2.0), of known content.

Written for this project (the layout learned from OrbbecSDK_v2's src/media/ros, MIT; no SDK
code copied): per stream a topic ``/cam/sensor_<S>/frameType_<F>`` of Image messages with
the SDK's extra fields, one ``/cam/streamProfileType_<T>`` profile (size, fps, intrinsics,
k1..k6 p1 p2, the depth->colour extrinsic in mm), ``/cam/property`` with the bag-file
version and ``/cam/deviceInfo``. What the SDK (pyorbbecsdk2 2.1.2) requires: the md5sums
below, LZ4 chunks with independent blocks + content checksum + no stored size (or none).

Frame i carries its index: IR pixel (0, 0) = i, depth = ``depth_mm0 + 10 i`` mm everywhere,
colour pixel (0, 0) = (i, 0, 200), so a test can tell which frames were paired.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer

MD5_IMAGE = '060021388200f6f0f447d0fcd9c64743'  # == sensor_msgs/Image's
MD5_OTHER = '0123456789abcdef0123456789abcdef'  # the SDK checks only the image md5 and these
MD5_DEVINFO = 'afef5328bb4abebd1a309e1ea8b26b3a'
HDR = ('\n' + '=' * 80 + '\nMSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n')
DEF_IMAGE = ('Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n'
             'uint32 step\nuint8[] data\nfloat32 depth_units\nuint64 number\n'
             'uint64 timestamp_usec\nuint64 timestamp_systemusec\nuint64 timestamp_globalusec\n'
             'uint8[] metadata\nuint32 metadatasize\nuint8 pixel_bit_size\n' + HDR)
DEF_PROFILE = ('Header header\nuint8 streamType\nuint8 format\nfloat32[9] rotationMatrix\n'
               'float32[3] translationMatrix\nuint16 width\nuint16 height\nuint16 fps\n'
               'float32[4] cameraIntrinsic\nfloat32[8] cameraDistortion\nuint8 distortionModel\n'
               + HDR)
DEF_PROPERTY = 'Header header\nuint32 propertyId\nuint8[] data\nuint32 datasize\n' + HDR
DEF_DEVINFO = ('Header header\nstring name\nstring fullName\nstring asicName\nuint16 vid\n'
               'uint16 pid\nstring uid\nstring sn\nstring fwVersion\nstring hwVersion\n'
               'string supportedSdkVersion\nstring connectionType\nuint16 type\n'
               'uint8 backendType\nstring ipAddress\nstring localMac\n' + HDR)
# OB enums: sensor / frame / stream type IR=1 COLOR=2 DEPTH=3; formats; ROS-style encodings
SENSOR = {'ir': 1, 'colour': 2, 'depth': 3}
FORMATS = {'Y8': (9, 'mono8', 1), 'Y16': (8, 'mono16', 2), 'RGB': (22, 'rgb8', 3),
           'BGR': (23, 'bgr8', 3), 'Z16': (28, 'z16', 2)}
FEMTO_BOLT_PID = 0x066B  # depth is a plain video sensor for this product id


@dataclass
class Stream:
    width: int
    height: int
    fmt: str
    K: tuple[float, float, float, float]           # fx, fy, cx, cy
    D: tuple[float, ...] = (0.0,) * 8              # k1 k2 k3 k4 k5 k6 p1 p2
    bits: int = 8


@dataclass
class Recording:
    ir: Stream = field(default_factory=lambda: Stream(
        160, 100, 'Y16', (145.0, 146.0, 79.5, 49.5), (0.02, -0.01, 0.003, 0, 0, 0, 0.0005,
                                                       -0.0002), bits=10))
    colour: Stream = field(default_factory=lambda: Stream(
        160, 120, 'RGB', (130.0, 131.0, 80.5, 60.5), (0.1, -0.05, 0.0, 0, 0, 0, 0.001, -0.001)))
    depth: bool = True
    frames: int = 8
    fps: int = 30
    t0_us: int = 1_700_000_000_000_000
    stamps_us: list[int] | None = None             # default: t0 + i / fps
    rotation: tuple[float, ...] = (1, 0, 0, 0, 1, 0, 0, 0, 1)
    translation_mm: tuple[float, float, float] = (-25.0, 1.5, 0.5)
    depth_mm0: int = 400
    compression: str = 'lz4'                       # '' | 'lz4' | 'bz2'

    def stamps(self) -> list[int]:
        return self.stamps_us or [self.t0_us + round(i * 1e6 / self.fps)
                                  for i in range(self.frames)]


def _s(x: str) -> bytes:
    b = x.encode()
    return struct.pack('<I', len(b)) + b


def _arr(b: bytes) -> bytes:
    return struct.pack('<I', len(b)) + b


def _header(seq: int, t_ns: int) -> bytes:
    return struct.pack('<III', seq, t_ns // 10**9, t_ns % 10**9) + _s('')


def frame_pixels(rec: Recording, kind: str, i: int) -> np.ndarray:
    """The image of stream ``kind`` in frame ``i``."""
    if kind == 'depth':
        return np.full((rec.ir.height, rec.ir.width), rec.depth_mm0 + 10 * i, '<u2')
    st = rec.ir if kind == 'ir' else rec.colour
    yy, xx = np.mgrid[0:st.height, 0:st.width]
    if kind == 'ir':
        img = (xx * 3 + yy + 1) % (1 << st.bits)
        img[0, 0] = i
        return img.astype('<u2' if st.fmt == 'Y16' else np.uint8)
    img = np.stack([xx % 256, yy % 256, np.full_like(xx, 200)], -1).astype(np.uint8)
    img[0, 0] = (i, 0, 200)
    return img[..., ::-1].copy() if st.fmt == 'BGR' else img


def _image_msg(rec: Recording, kind: str, i: int, t_us: int) -> bytes:
    st = rec.ir if kind == 'ir' else rec.colour if kind == 'colour' else Stream(
        rec.ir.width, rec.ir.height, 'Z16', rec.ir.K, bits=16)
    _, enc, bpp = FORMATS[st.fmt]
    data = frame_pixels(rec, kind, i).tobytes()
    return (_header(i, t_us * 1000) + struct.pack('<II', st.height, st.width) + _s(enc)
            + struct.pack('<BI', 0, st.width * bpp) + _arr(data) + struct.pack('<f', 1.0)
            + struct.pack('<QQQQ', i, t_us, t_us, t_us) + _arr(b'') + struct.pack('<I', 0)
            + struct.pack('<B', st.bits))


def write_recording(path: Path, rec: Recording) -> Path:
    """Write ``rec`` to ``path`` (replaced)."""
    path = Path(path)
    path.unlink(missing_ok=True)
    writer = Writer(path)
    if rec.compression:
        writer.set_compression(Writer.CompressionFormat[rec.compression.upper()])
    if rec.compression == 'lz4':  # what ROS1's roslz4 (and so the SDK) accepts
        import lz4.frame

        writer.compressor = lambda x: lz4.frame.compress(  # type: ignore[method-assign]
            x, block_linked=False, content_checksum=True, store_size=False)
    kinds = ['ir', 'colour'] + (['depth'] if rec.depth else [])
    stamps = rec.stamps()
    t0 = stamps[0] * 1000
    with writer as w:
        conns = {k: w.add_connection(f'/cam/sensor_{SENSOR[k]}/frameType_{SENSOR[k]}',
                                     'sensor_msgs/msg/Image', msgdef=DEF_IMAGE,
                                     md5sum=MD5_IMAGE) for k in kinds}
        for i, t_us in enumerate(stamps):
            for k in kinds:
                w.write(conns[k], t_us * 1000, _image_msg(rec, k, i, t_us))
        for k in kinds:
            st = rec.ir if k in ('ir', 'depth') else rec.colour
            fmt = 'Z16' if k == 'depth' else st.fmt
            rot, tr = ((rec.rotation, rec.translation_mm) if k == 'depth'
                       else ((0.0,) * 9, (0.0,) * 3))
            msg = (_header(0, t0) + struct.pack('<BB', SENSOR[k], FORMATS[fmt][0])
                   + struct.pack('<9f', *rot) + struct.pack('<3f', *tr)
                   + struct.pack('<HHH', st.width, st.height, rec.fps)
                   + struct.pack('<4f', *st.K) + struct.pack('<8f', *st.D)
                   + struct.pack('<B', 3))
            c = w.add_connection(f'/cam/streamProfileType_{SENSOR[k]}',
                                 'custom_msg/msg/OBStreamProfileInfo', msgdef=DEF_PROFILE,
                                 md5sum=MD5_OTHER)
            w.write(c, t0, msg)
        c = w.add_connection('/cam/property', 'custom_msg/msg/OBProperty', msgdef=DEF_PROPERTY,
                             md5sum=MD5_OTHER)
        version = struct.pack('<d', 2.1)  # property 0: bag-file version (major must be 2)
        w.write(c, t0, _header(0, t0) + struct.pack('<I', 0) + _arr(version)
                + struct.pack('<I', len(version)))
        c = w.add_connection('/cam/deviceInfo', 'custom_msg/msg/OBDeviceInfo',
                             msgdef=DEF_DEVINFO, md5sum=MD5_DEVINFO)
        w.write(c, t0, _header(0, t0) + _s('Test') + _s('Test recording') + _s('')
                + struct.pack('<HH', 0x2BC5, FEMTO_BOLT_PID) + _s('uid0') + _s('TEST0001')
                + _s('1.0.0') + _s('1.0') + _s('2.0.0') + _s('USB3.0')
                + struct.pack('<HB', 0, 0) + _s('') + _s(''))
    return path
