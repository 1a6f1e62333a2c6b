"""source: opencv on generated files (videos, 16-bit PNG sequences, FFV1) and a stand-in
device: frame counts, pairing by capture time with drops, bit depth, pixel formats, end of
file, a missing device, a vanished device reopened."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stereofas_ros.errors import ConfigError, DeviceError
from stereofas_ros.sources import OpenCVSource, StreamConfig
from stereofas_ros.sources.opencv import Pairer, Stream, ir_frame

W, H = 48, 32


def write_video(path, n, fps, value=lambda k: k * 20):
    """n flat colour frames, frame k of blue-green-red (value(k), 0, 255 - value(k))."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*'MJPG'), fps, (W, H))
    for k in range(n):
        w.write(np.full((H, W, 3), (value(k), 0, 255 - value(k)), np.uint8))
    w.release()
    return str(path)


def ir_image(k, bits):
    yy, xx = np.mgrid[0:H, 0:W]
    img = ((xx * 37 + yy * 11 + k * 5) % (1 << bits)).astype(np.uint16)
    img[0, 0] = (1 << bits) - 1
    return img


def write_png_sequence(folder, n, bits):
    folder.mkdir(exist_ok=True)
    for k in range(n):
        assert cv2.imwrite(str(folder / f'ir_{k:04d}.png'), ir_image(k, bits))
    return str(folder / 'ir_%04d.png')


def test_video_and_16bit_png_sequence_counts_bits_and_end(tmp_path):
    rgb = StreamConfig('rgb', write_video(tmp_path / 'rgb.avi', 5, 30), W, H, fps=30)
    ir = StreamConfig('ir', write_png_sequence(tmp_path / 'seq', 5, 12), W, H, fps=30,
                      ir=True, ir_format='Y16', ir_bits=12)
    src = OpenCVSource(rgb, ir)
    caps = [src.grab(i) for i in range(5)]
    for k, c in enumerate(caps):
        assert c.ir.dtype == np.uint16 and np.array_equal(c.ir, ir_image(k, 12) >> 2)
        assert c.speckle is c.ir and c.ir.max() == 1023
        assert c.rgb.shape == (H, W, 3) and abs(int(c.rgb[5, 5, 2]) - k * 20) <= 4  # RGB order
        assert c.device_time_ns is None  # a file's times are not a clock
    with pytest.raises(DeviceError, match='end of'):
        src.grab(5)
    with pytest.raises(DeviceError, match='end of'):  # and stays at the end
        src.grab(6)
    assert src.dropped == {'rgb': 0, 'ir': 0}
    src.close()


def test_pairing_by_capture_time_counts_the_drops(tmp_path):
    # colour at 30 fps, IR at 15 fps: every other colour frame has no IR partner
    rgb = StreamConfig('rgb', write_video(tmp_path / 'rgb.avi', 12, 30), W, H, fps=30)
    ir = StreamConfig('ir', write_png_sequence(tmp_path / 'seq', 6, 10), W, H, fps=15,
                      ir=True)
    src = OpenCVSource(rgb, ir, tolerance_s=0.010)
    for i in range(6):
        c = src.grab(i)
        assert abs(int(c.rgb[5, 5, 2]) - 2 * i * 20) <= 4  # colour frame 2i with IR frame i
        assert np.array_equal(c.ir, ir_image(i, 10))  # auto: uint16 kept at 10 bits
    assert src.dropped == {'rgb': 5, 'ir': 0}
    with pytest.raises(DeviceError, match='end of'):
        src.grab(6)


def test_ffv1_16bit_video_keeps_its_bits(tmp_path):
    path = str(tmp_path / 'ir.mkv')
    w = cv2.VideoWriter(path, cv2.CAP_FFMPEG, cv2.VideoWriter.fourcc(*'FFV1'), 30, (W, H),
                        [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U,
                         cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    if not w.isOpened():
        pytest.skip('this OpenCV build writes no 16-bit FFV1')
    for k in range(3):
        w.write(ir_image(k, 10))
    w.release()
    stream = Stream(StreamConfig('ir', path, W, H, ir=True, ir_format='Y16', ir_bits=10))
    times = []
    for k in range(3):
        t, img = stream.read()
        times.append(t)
        assert img.dtype == np.uint16 and np.array_equal(img, ir_image(k, 10))
    assert np.diff(times).tolist() == pytest.approx([33.3e6, 33.3e6], abs=1.5e6)
    with pytest.raises(DeviceError, match='end of'):
        stream.read()


def test_ir_buffer_formats():
    cfg = StreamConfig('ir', '0', 4, 2, ir=True, ir_format='Y16', ir_bits=12)
    values = np.array([[0, 4095, 4, 8], [12, 16, 20, 400]], '<u2')
    raw = values.view(np.uint8).reshape(1, -1)  # what V4L2 hands back with CONVERT_RGB off
    assert np.array_equal(ir_frame(raw, cfg), values >> 2)
    yuyv = np.array([[[10, 128], [20, 128], [30, 128], [40, 128]],
                     [[50, 128], [60, 128], [70, 128], [80, 128]]], np.uint8)
    grey = ir_frame(yuyv.reshape(1, -1), StreamConfig('ir', '0', 4, 2, ir=True,
                                                      ir_format='YUYV'))
    assert grey.dtype == np.uint8 and grey.tolist() == [[10, 20, 30, 40], [50, 60, 70, 80]]
    y8 = np.arange(8, dtype=np.uint8).reshape(2, 4)
    assert np.array_equal(ir_frame(np.dstack([y8] * 3), StreamConfig('ir', '0', 4, 2, ir=True,
                                                                     ir_format='Y8')), y8)


def test_missing_device_file_and_bad_pattern(tmp_path):
    with pytest.raises(DeviceError, match="openable device '/dev/video99'"):
        Stream(StreamConfig('rgb', '/dev/video99', W, H))
    with pytest.raises(ConfigError, match='video file'):
        Stream(StreamConfig('rgb', str(tmp_path / 'none.avi'), W, H))
    with pytest.raises(ConfigError, match='image sequence'):
        Stream(StreamConfig('ir', str(tmp_path / 'ir_%04d.png'), W, H, ir=True))
    with pytest.raises(ConfigError, match='fourcc'):
        Stream(StreamConfig('rgb', '0', W, H, fourcc='MJPEG'))


class FakeCapture:
    """A device that delivers ``frames`` frames and then vanishes."""

    def __init__(self, opened, frames):
        self.opened, self.frames, self.t = opened, frames, 0.0

    def isOpened(self):  # noqa: N802 - cv2's name
        return self.opened

    def read(self):
        if self.frames <= 0:
            return False, None
        self.frames -= 1
        self.t += 33.0
        return True, np.full((H, W, 3), 50, np.uint8)

    def get(self, prop):
        return self.t if prop == cv2.CAP_PROP_POS_MSEC else 0.0

    def release(self):
        self.opened = False


def test_a_vanished_device_is_reopened_and_logged_once():
    now = [100.0]
    opens = iter([FakeCapture(True, 2), FakeCapture(False, 0), FakeCapture(True, 5)])
    log = []
    stream = Stream(StreamConfig('rgb', '/dev/video4', W, H), opener=lambda cfg: next(opens),
                    log=log.append, clock=lambda: now[0], reopen_s=1.0)
    assert [stream.read()[0] for _ in range(2)] == [33_000_000, 66_000_000]  # device times
    for _ in range(3):  # lost: each read says so; nothing is retried within reopen_s
        with pytest.raises(DeviceError, match='lost: reopening every 1 s'):
            stream.read()
    now[0] += 1.5
    with pytest.raises(DeviceError, match='lost'):  # the first reopen fails
        stream.read()
    now[0] += 1.5
    t, img = stream.read()  # the second one works
    assert img.shape == (H, W, 3) and t == 33_000_000
    assert log == ['rgb device /dev/video4 lost: reopening every 1 s',
                   'rgb device /dev/video4 reopened']


def test_pairer_drops_the_older_frame_and_gives_up_after_max_drops():
    a = iter([(0, 'a0'), (10, 'a1'), (20, 'a2'), (30, 'a3'), (1000, 'a4')])
    b = iter([(9, 'b0'), (31, 'b1'), (40, 'b2'), (50, 'b3'), (60, 'b4'), (999, 'b5')])
    p = Pairer(lambda: next(a), lambda: next(b), tolerance_ns=2, max_drops=3)
    assert p.next_pair() == ((10, 'a1'), (9, 'b0'))  # a0 had no partner
    assert p.next_pair() == ((30, 'a3'), (31, 'b1'))  # a2 neither
    assert p.dropped == [2, 0]
    assert p.next_pair() is None  # a4 is far ahead: b2, b3, b4 dropped, then it gives up
    assert p.dropped == [2, 3]
    assert p.next_pair() == ((1000, 'a4'), (999, 'b5'))  # both were kept for the next call


def test_driver_on_files_publishes_each_pair_once_then_reports_the_end(
        ros_context, spinner, tmp_path):
    from conftest import wait_until
    from test_driver_node import Collector, make_driver

    rgb = write_video(tmp_path / 'rgb.avi', 6, 10)
    ir = write_png_sequence(tmp_path / 'seq', 6, 10)
    col = spinner.add(Collector(ros_context))  # first, so that it is discovered early
    driver = spinner.add(make_driver(ros_context, tmp_path, source='opencv', fps=10.0,
                                     **{'opencv.rgb_device': rgb, 'opencv.ir_device': ir,
                                        'rgb.width': W, 'rgb.height': H, 'ir.width': W,
                                        'ir.height': H, 'ir.encoding': 'mono16'}))
    try:
        assert wait_until(lambda: driver.errors > 0, timeout=20.0)  # the files ended
        assert driver.index == 6 and driver.source.dropped == {'rgb': 0, 'ir': 0}
        # what reached the subscriber (best effort: the first frames can go before it is
        # discovered): rgb and ir of one pair with one stamp, 10-bit IR
        wait_until(lambda: col.count(1), timeout=2.0)
        with col.lock:
            ir_msgs, rgb_msgs = list(col.images['ir']), list(col.images['rgb'])
        assert ir_msgs and {m.header.stamp.nanosec for m in ir_msgs} <= {
            m.header.stamp.nanosec for m in rgb_msgs}
        from stereofas_ros.ros.conversions import image_to_numpy

        assert {int(image_to_numpy(m).max()) for m in ir_msgs} == {1023}
        assert driver.source is not None  # the node lives on, saying why there is no frame
    finally:
        driver.close()
        driver.destroy_node()
