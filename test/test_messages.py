"""The hand-written Image serializer (offline.messages.image_message, the live acquisition's
hot path) gives the typestore serializer's bytes, for every encoding and frame-id length
(CDR alignment), and rclpy reads them."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Image

from stereofas_ros.bag import default_typestore
from stereofas_ros.contract import IMAGE
from stereofas_ros.offline import encode, image_message, make_header
from stereofas_ros.pipeline import image_array

SHAPES = {'rgb8': (5, 7, 3), 'bgr8': (3, 4, 3), 'mono8': (6, 5), 'mono16': (4, 3),
          '16UC1': (2, 9), '8UC4': (3, 3, 4)}


def typestore_image(arr: np.ndarray, encoding: str, header) -> bytes:
    t = default_typestore().types
    h, w = arr.shape[:2]
    step = w * arr.dtype.itemsize * (1 if arr.ndim == 2 else arr.shape[2])
    return encode(t[IMAGE](header=header, height=h, width=w, encoding=encoding,
                           is_bigendian=0, step=step, data=arr.reshape(-1).view(np.uint8)),
                  IMAGE)


@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'camera_rgb_optical_frame',
                                      'camera_ir_optical_frame'])
@pytest.mark.parametrize('encoding', list(SHAPES))
def test_image_message_is_the_typestore_serialization(frame_id, encoding):
    rng = np.random.default_rng(len(frame_id))
    arr = rng.integers(0, 200, SHAPES[encoding]).astype(
        np.uint16 if '16' in encoding else np.uint8)
    header = make_header(1_765_516_812_123_456_789, frame_id)
    raw = image_message(arr, encoding, header)
    assert raw == typestore_image(arr, encoding, header)
    msg = deserialize_message(raw, Image)
    assert msg.header.frame_id == frame_id and msg.encoding == encoding
    assert msg.header.stamp.sec == 1_765_516_812 and msg.header.stamp.nanosec == 123_456_789
    np.testing.assert_array_equal(image_array(msg), arr)


def test_a_non_contiguous_array_is_written_as_its_pixels():
    arr = np.arange(60, dtype=np.uint8).reshape(6, 10)[:, ::2]
    header = make_header(1, 'x')
    assert image_message(arr, 'mono8', header) == typestore_image(
        np.ascontiguousarray(arr), 'mono8', header)
