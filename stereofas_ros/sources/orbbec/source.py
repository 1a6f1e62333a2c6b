"""An Orbbec module (SDK v2) or one of its recordings (.bag) as a frame source.

Colour -> rgb, IR -> ir and speckle (the module's IR sensor sees the laser pattern: a laser-on
IR frame is the speckle image, and without a flood/laser interleave it is the IR image too),
the device's depth (Orbbec ASIC, registered to the IR sensor) -> ``Capture.depth_mm`` when
asked for. Each capture carries the IR frame's device timestamp. The frames of one capture
come from one SDK frameset with every stream in it (frame aggregation "full frame").
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stereofas_ros.errors import DeviceError, StereofasError
from stereofas_ros.sources.base import Capture, DeviceCalibration
from stereofas_ros.sources.orbbec.bagcheck import check_bag
from stereofas_ros.sources.orbbec.calibration import camera_model, extrinsics_from_mm
from stereofas_ros.sources.orbbec.convert import colour_image, depth_image, ir_image
from stereofas_ros.sources.orbbec.sdk import SdkContext, open_context

# A finished playback's last framesets can still be on their way through the SDK's frame
# sync (later on a loaded machine): the end is when this many waits of DRAIN_MS give none.
DRAIN_MS, DRAIN_WAITS = 200, 2
PLAYBACK_LASER = ('a recording plays the laser as it was recorded; laser control needs a'
                  ' live device')


@dataclass(frozen=True)
class OrbbecConfig:
    """What to open: a recording (``playback_file``) or a live device (``serial``, '' = the
    first one), the streams' sizes and rate for a live device (0 = its default), whether the
    device's depth is streamed, the extensions folder ('' = none loaded)."""

    playback_file: str = ''
    serial: str = ''
    rate: float = 1.0
    loop: bool = False
    depth: bool = False
    extensions_dir: str = ''
    rgb_size: tuple[int, int] = (0, 0)
    ir_size: tuple[int, int] = (0, 0)
    fps: int = 0
    timeout_ms: int = 1000


def _frame_size(frame: Any) -> tuple[int, int]:
    return int(frame.get_width()), int(frame.get_height())


class OrbbecSource:
    """See the module docstring. Every SDK error becomes a DeviceError."""

    def __init__(self, config: OrbbecConfig) -> None:
        self.config = config
        self.playback = bool(config.playback_file)
        if self.playback:
            check_bag(config.playback_file)  # before the SDK sees the file
        self._ctx: SdkContext | None = open_context(config.extensions_dir)
        self._lock = threading.Lock()
        try:
            self._open()
        except StereofasError:
            self.close()
            raise
        except Exception as exc:  # the SDK's OBError and RuntimeError
            self.close()
            raise DeviceError(f'expected an Orbbec {self._what()} to open, got {exc}') from None

    def _what(self) -> str:
        return (f'recording {self.config.playback_file}' if self.playback
                else f'device {self.config.serial or "(the first one)"}')

    def _open(self) -> None:
        assert self._ctx is not None
        sdk, cfg = self._ctx.sdk, self.config
        if self.playback:
            if not Path(cfg.playback_file).is_file():
                raise DeviceError(f'expected a recording at {cfg.playback_file}, got none')
            self.device = sdk.PlaybackDevice(cfg.playback_file)
            self.device.set_playback_rate(float(cfg.rate))
        else:
            devices = self._ctx.context.query_devices()
            if devices.get_count() == 0:
                raise DeviceError('expected an Orbbec device on USB, got none (udev rules'
                                  ' installed? see the README, "Real hardware")')
            self.device = (devices.get_device_by_serial_number(cfg.serial) if cfg.serial
                           else devices.get_device_by_index(0))
        self.pipe = sdk.Pipeline(self.device)
        types = sdk.OBSensorType
        sensors = self.device.get_sensor_list()
        present = {sensors[i].get_type() for i in range(len(sensors))}
        wanted = {'rgb': (types.COLOR_SENSOR, cfg.rgb_size), 'ir': (types.IR_SENSOR, cfg.ir_size)}
        if cfg.depth:
            wanted['depth'] = (types.DEPTH_SENSOR, cfg.ir_size)
        missing = [k for k, (t, _) in wanted.items() if t not in present]
        if missing:
            raise DeviceError(f'expected {", ".join(missing)} stream(s) on the {self._what()},'
                              f' got sensors {sorted(str(t).split(".")[-1] for t in present)}')
        self.sdk_config = sdk.Config()
        self.profiles: dict[str, Any] = {}
        for name, (sensor, size) in wanted.items():
            plist = self.pipe.get_stream_profile_list(sensor)
            profile = None
            if not self.playback and (size[0] or cfg.fps):
                try:
                    profile = plist.get_video_stream_profile(size[0], size[1],
                                                             sdk.OBFormat.UNKNOWN_FORMAT,
                                                             int(cfg.fps))
                except Exception:  # the SDK's OBError: not offered
                    profile = None  # not offered: the default, and the sizes say so
            profile = profile or plist.get_default_video_stream_profile()
            self.profiles[name] = profile
            self.sdk_config.enable_stream(profile)
        if cfg.depth:
            ir, depth = (_frame_size(self.profiles[n]) for n in ('ir', 'depth'))
            if ir != depth:
                raise DeviceError(f'expected the device depth at the IR size {ir}, got {depth}')
        self.sdk_config.set_frame_aggregate_output_mode(
            sdk.OBFrameAggregateOutputMode.FULL_FRAME_REQUIRE)
        self.pipe.start(self.sdk_config)
        self.running = True

    # -- what the device knows -------------------------------------------------------------

    def sizes(self) -> dict[str, tuple[int, int]]:
        """(width, height) of the rgb and ir streams."""
        return {n: _frame_size(self.profiles[n]) for n in ('rgb', 'ir')}

    def calibration(self) -> DeviceCalibration:
        """The factory calibration of the streams in use (see ``calibration``)."""
        models, notes = {}, []
        for name in ('rgb', 'ir'):
            prof = self.profiles[name]
            k, d = prof.get_intrinsic(), prof.get_distortion()
            w, h = _frame_size(prof)
            models[name], note = camera_model(
                k.fx, k.fy, k.cx, k.cy, w, h, (d.k1, d.k2, d.k3, d.k4, d.k5, d.k6, d.p1, d.p2),
                name)
            if note:
                notes.append(note)
        ext = self._extrinsic()
        if ext is None:
            notes.append("the device gives no IR-to-colour extrinsic: the rig's is used")
        return DeviceCalibration(models['rgb'], models['ir'], None if ext is None else
                                 extrinsics_from_mm(ext.rot.ravel(), ext.transform.ravel()),
                                 tuple(notes))

    def _extrinsic(self) -> Any:
        """IR -> colour; the SDK binds IR to the depth sensor's extrinsic, which it finds
        only through a depth profile: the one in use, else the depth sensor's default."""
        assert self._ctx is not None
        candidates = [self.profiles['ir'], self.profiles.get('depth')]
        try:
            candidates.append(self.pipe.get_stream_profile_list(
                self._ctx.sdk.OBSensorType.DEPTH_SENSOR).get_default_video_stream_profile())
        except Exception:  # the SDK's OBError: no depth sensor
            pass
        for prof in candidates:
            if prof is None:
                continue
            try:
                return prof.get_extrinsic_to(self.profiles['rgb'])
            except Exception:  # the SDK's OBError: no path between the two
                continue
        return None

    def set_laser(self, on: bool) -> str:
        """Switch the laser projector; '' when done, else why not."""
        if self.playback:
            return PLAYBACK_LASER
        assert self._ctx is not None
        sdk = self._ctx.sdk
        prop = sdk.OBPropertyID.OB_PROP_LASER_BOOL
        try:
            if not self.device.is_property_supported(prop,
                                                     sdk.OBPermissionType.PERMISSION_WRITE):
                return 'this device offers no laser switch (OB_PROP_LASER_BOOL)'
            self.device.set_bool_property(prop, bool(on))
        except Exception as exc:  # the SDK's OBError
            return f'the device refused: {exc}'
        return ''

    # -- frames ----------------------------------------------------------------------------

    def _ended(self) -> bool:
        assert self._ctx is not None
        stopped = self._ctx.sdk.OBPlaybackStatus.STOPPED
        return self.playback and self.device.get_playback_status() == stopped

    def _frameset(self) -> Any:
        restarted = False
        while True:
            if not self._ended():
                fs = self.pipe.wait_for_frames(int(self.config.timeout_ms))
                if fs is not None:
                    return fs
                if not self._ended():
                    raise DeviceError(f'expected a frameset within {self.config.timeout_ms} ms'
                                      f' from the {self._what()}, got none')
            # The player stops once it has read the file; its last framesets may still be
            # on their way: drain them before calling it the end.
            for _ in range(DRAIN_WAITS):
                fs = self.pipe.wait_for_frames(DRAIN_MS)
                if fs is not None:
                    return fs
            if not self.config.loop or restarted:
                raise DeviceError(f'expected more frames, got the end of the {self._what()}')
            self.pipe.stop()
            self.pipe.start(self.sdk_config)
            restarted = True

    def grab(self, index: int) -> Capture:
        with self._lock:
            if self._ctx is None:
                raise DeviceError('the Orbbec source is closed')
            try:
                fs = self._frameset()
                colour, ir = fs.get_color_frame(), fs.get_ir_frame()
                depth = fs.get_depth_frame() if self.config.depth else None
                if colour is None or ir is None or (self.config.depth and depth is None):
                    raise DeviceError('expected a frameset with colour, IR'
                                      f'{" and depth" if self.config.depth else ""}, got part')
                rgb = colour_image(colour.get_format().name, colour.get_data(),
                                   *_frame_size(colour))
                ir_img = ir_image(ir.get_format().name, ir.get_data(), *_frame_size(ir),
                                  bits=int(ir.get_pixel_available_bit_size()))
                depth_mm = None if depth is None else depth_image(
                    depth.get_format().name, depth.get_data(), *_frame_size(depth),
                    scale_mm=float(depth.get_depth_scale()))
                stamp_ns = int(ir.get_timestamp_us()) * 1000
            except StereofasError:
                raise
            except Exception as exc:  # the SDK's OBError and RuntimeError
                raise DeviceError(f'expected frames from the {self._what()}, got {exc}') from None
        return Capture(rgb=rgb, ir=ir_img, speckle=ir_img, depth_mm=depth_mm,
                       device_time_ns=stamp_ns)

    def close(self) -> None:
        with self._lock:
            if getattr(self, 'running', False):
                try:
                    self.pipe.stop()
                except Exception:  # the SDK's OBError: stopping a device that went away
                    pass
                self.running = False
            self.pipe = self.device = None
            if self._ctx is not None:
                self._ctx.close()
                self._ctx = None
