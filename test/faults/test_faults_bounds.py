"""Fault injection, bounds: every input that sizes memory is checked before anything is
allocated, with one clear error (table-driven; each row is one bad input and the exact
error it must give)."""

from __future__ import annotations

from types import SimpleNamespace as NS

import pytest

from stereofas_ros.bag.mcaprecords import McapCorrupt, chunk_data
from stereofas_ros.camera import camera_model_from_info, load_camera_model
from stereofas_ros.contract import MAX_IMAGE_SIZE, MAX_TEXT_FILE_BYTES
from stereofas_ros.errors import CalibrationError, ImageFormatError
from stereofas_ros.pipeline import image_array

K = [500.0, 0, 320, 0, 500.0, 200, 0, 0, 1]


def info(**kw):
    base = dict(width=640, height=400, k=K, d=[], r=[1, 0, 0, 0, 1, 0, 0, 0, 1], p=[0] * 12,
                distortion_model='')
    return NS(**{**base, **kw})


def image(**kw):
    base = dict(width=4, height=2, encoding='mono8', is_bigendian=0, step=4, data=bytes(8))
    return NS(**{**base, **kw})


INFO_CASES = [
    ('huge', info(width=100000, height=100000),
     'depth camera_info: expected an image size of at most 8192x8192, got 100000x100000'),
    ('one side huge', info(width=640, height=8193),
     'depth camera_info: expected an image size of at most 8192x8192, got 640x8193'),
    ('zero', info(width=0, height=400),
     'depth camera_info: expected a positive image size, got 0x400'),
    ('negative', info(width=-5, height=400),
     'depth camera_info: expected a positive image size, got -5x400'),
    ('short K', info(k=K[:8]), 'expected 9 values in K of depth, got 8'),
    ('long P', info(p=[0.0] * 13), 'expected 0 or 12 values in P of depth, got 13'),
    ('huge D', info(d=[0.0] * 1000), 'expected at most 14 values in D of depth, got 1000'),
    ('nan K', info(k=[float('nan')] + K[1:]), 'expected a finite K'),
]


@pytest.mark.parametrize('name,msg,error', INFO_CASES, ids=[c[0] for c in INFO_CASES])
def test_camera_info_bounds(name, msg, error):
    with pytest.raises(CalibrationError) as exc:
        camera_model_from_info(msg, 'depth')
    assert str(exc.value).startswith(error)


def test_camera_info_bound_is_a_parameter():
    big = info(width=9000, height=400, k=[500.0, 0, 4500, 0, 500.0, 200, 0, 0, 1])
    assert camera_model_from_info(big, 'depth', max_size=16384).width == 9000
    with pytest.raises(CalibrationError, match='at most 500x500'):
        camera_model_from_info(info(), 'depth', max_size=500)


IMAGE_CASES = [
    ('huge', image(width=100000, height=100000, step=100000),
     'expected an image size of at most 8192x8192, got 100000x100000'),
    ('zero height', image(height=0), 'expected a positive image size, got 4x0'),
    ('step short', image(step=3), 'expected step >= 4 (4 px * 1 B) for mono8, got 3'),
    ('data short', image(data=bytes(7)),
     'expected 8 bytes of data (step 4 * height 2), got 7'),
    ('data long', image(data=bytes(9)),
     'expected 8 bytes of data (step 4 * height 2), got 9'),
    ('step vs mono16', image(encoding='mono16'),
     'expected step >= 8 (4 px * 2 B) for mono16, got 4'),
    ('unknown encoding', image(encoding='yuv422'), 'expected an encoding in ['),
    ('encoding not accepted', image(encoding='rgb8', step=12, data=bytes(24)),
     "ir/image_raw: expected an encoding in ['mono16', 'mono8'], got 'rgb8'"),
]


@pytest.mark.parametrize('name,msg,error', IMAGE_CASES, ids=[c[0] for c in IMAGE_CASES])
def test_image_bounds(name, msg, error):
    encodings = ('mono8', 'mono16') if name == 'encoding not accepted' else None
    what = 'ir/image_raw' if encodings else None
    with pytest.raises(ImageFormatError) as exc:
        image_array(msg, encodings, what)
    assert str(exc.value).startswith(error)


def test_image_bound_default_is_documented():
    assert MAX_IMAGE_SIZE == 8192
    ok = image_array(image(width=8192, height=1, step=8192, data=bytes(8192)))
    assert ok.shape == (1, 8192)


def camera_yaml(width=640, height=400):
    return (f'image_width: {width}\nimage_height: {height}\ncamera_name: ir\n'
            'camera_matrix: {rows: 3, cols: 3, data: [500, 0, 320, 0, 500, 200, 0, 0, 1]}\n'
            'distortion_model: plumb_bob\n'
            'distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n')


YAML_CASES = [
    ('huge size', lambda p: p.write_text(camera_yaml(100000, 100000)),
     'expected an image size of at most 8192x8192, got 100000x100000'),
    ('huge file', lambda p: p.write_bytes(b'#' * (MAX_TEXT_FILE_BYTES + 1)),
     f'expected a calibration file of at most {MAX_TEXT_FILE_BYTES} bytes, got'),
    ('binary', lambda p: p.write_bytes(bytes(range(256))),
     'expected UTF-8 text in'),
    ('latin-1', lambda p: p.write_bytes('camera_name: caméra\n'.encode('latin-1')),
     'expected UTF-8 text in'),
    ('folder', lambda p: p.mkdir(), 'expected a calibration file, got a folder at'),
    ('missing', lambda p: None, 'expected a readable calibration file, got no file at'),
    ('not a mapping', lambda p: p.write_text('- 1\n- 2\n'),
     'expected a YAML mapping in'),
    ('not YAML', lambda p: p.write_text('a: [1, 2\n'), 'expected valid YAML in'),
    ('size text', lambda p: p.write_text(camera_yaml('wide', 400)),
     "expected integer image_width and image_height, got 'wide'"),
]


@pytest.mark.parametrize('name,make,error', YAML_CASES, ids=[c[0] for c in YAML_CASES])
def test_calibration_yaml_faults(tmp_path, name, make, error):
    p = tmp_path / 'ir.yaml'
    make(p)
    with pytest.raises(CalibrationError) as exc:
        load_camera_model(p)
    assert error in str(exc.value)


def test_chunk_size_field_refused_before_allocation():
    # a damaged uncompressed_size of 2**62 on a zstd chunk: refused, not allocated
    chunk = NS(compression='zstd', uncompressed_size=2**62, data=b'\x00' * 16,
               uncompressed_crc=0)
    with pytest.raises(McapCorrupt, match='expected an uncompressed size of at most'):
        chunk_data(chunk)


def test_chunk_index_beyond_the_file_is_refused_before_reading(tmp_path):
    from mcap.records import ChunkIndex

    from stereofas_ros.bag.mcapverify import load_chunk

    p = tmp_path / 'x.mcap'
    p.write_bytes(bytes(100))
    ci = ChunkIndex(message_start_time=0, message_end_time=0, chunk_start_offset=50,
                    chunk_length=2**62, message_index_offsets={}, message_index_length=0,
                    compression='', compressed_size=0, uncompressed_size=0)
    with open(p, 'rb') as f, pytest.raises(McapCorrupt, match='expected a chunk within the'
                                           ' file'):
        load_chunk(f, ci)
