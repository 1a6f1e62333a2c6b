"""The camera driver's device sources: their parameters and how they are opened.

``source: opencv`` opens two OpenCV streams (devices, video files or image sequences),
paired by capture time (``sources.opencv``).

``source: orbbec`` opens an Orbbec module or recording (``sources.orbbec``); its streams'
sizes and factory calibration are known only once it is open, so the driver opens it before
it builds its camera models. ``depth.source: device`` publishes the module's own depth.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

from stereofas_ros.camera import Rig, save_rig
from stereofas_ros.ros.params import Param
from stereofas_ros.sources import (
    DeviceClock,
    OpenCVSource,
    OrbbecConfig,
    OrbbecSource,
    StreamConfig,
)
from stereofas_ros.sources.opencv import IR_FORMATS

DEPTH_SOURCES = ('software', 'device')
DEVICE_SPECS = [
    Param('opencv.rgb_device', '0', 'colour: a device index, /dev/videoN, a video file or an'
          ' image sequence (printf pattern, e.g. rgb_%04d.png)', read_only=True),
    Param('opencv.ir_device', '1', 'IR: as opencv.rgb_device (16-bit PNG sequences and FFV1'
          ' videos keep their 16 bits)', read_only=True),
    Param('opencv.rgb_fourcc', '', "colour device pixel format (e.g. 'MJPG', 'YUYV'); empty:"
          " the device's", read_only=True),
    Param('opencv.ir_fourcc', '', "IR device pixel format (e.g. 'GREY', 'Y16 ', 'YUYV');"
          " empty: the device's", read_only=True),
    Param('opencv.ir_format', 'auto', 'how IR buffers are read: Y8, Y16 (opencv.ir_bits'
          ' significant bits), YUYV (its grey plane), auto (by dtype and shape)',
          read_only=True, choices=IR_FORMATS),
    Param('opencv.ir_bits', 10, 'significant bits of 16-bit IR values (to 10 bits)',
          read_only=True, range=(1, 16)),
    Param('opencv.pair_tolerance_s', 0.0, 'rgb and ir frames pair within this capture-time'
          ' difference (s); 0: half a frame period', read_only=True, range=(0.0, 1.0)),
    Param('depth.source', 'software', "depth/image_raw from 'software' (speckle_depth, or the"
          " acquisition's matcher, on the speckle image) or 'device' (the module's own depth:"
          ' source orbbec)', read_only=True, choices=DEPTH_SOURCES),
    Param('orbbec.playback_file', '', 'an Orbbec SDK recording (.bag) to play instead of a live'
          ' device', read_only=True),
    Param('orbbec.serial', '', 'serial number of the Orbbec device; empty: the first one',
          read_only=True),
    Param('orbbec.rate', 1.0, 'playback rate of orbbec.playback_file (1: as recorded)',
          read_only=True, range=(0.1, 16.0)),
    Param('orbbec.loop', False, 'play orbbec.playback_file again from its start at its end',
          read_only=True),
    Param('orbbec.extensions_dir', '', "the SDK's extension libraries (proprietary, licensed"
          ' with Orbbec hardware only); empty: none is loaded', read_only=True),
]


def open_orbbec(p: Mapping[str, Any], sizes: Mapping[str, tuple[int, int]]
                ) -> tuple[OrbbecSource, DeviceClock]:
    """The source the parameters ``p`` name, and the clock that maps its timestamps (a
    playback's device time runs ``orbbec.rate`` times faster). Raises DeviceError."""
    playback = p['orbbec.playback_file']
    source = OrbbecSource(OrbbecConfig(
        playback_file=playback, serial=p['orbbec.serial'], rate=float(p['orbbec.rate']),
        loop=bool(p['orbbec.loop']), depth=p['depth.source'] == 'device',
        extensions_dir=p['orbbec.extensions_dir'], rgb_size=sizes['rgb'],
        ir_size=sizes['ir'], fps=int(round(p['fps']))))
    return source, DeviceClock(rate=float(p['orbbec.rate']) if playback else 1.0)


def open_opencv(p: Mapping[str, Any], sizes: Mapping[str, tuple[int, int]],
                log: Callable[[str], object]) -> tuple[OpenCVSource, DeviceClock]:
    """The two streams the parameters name (DeviceError, ConfigError), and the clock for a
    device's capture times."""
    fps = float(p['fps'])
    rgb = StreamConfig('rgb', p['opencv.rgb_device'], *sizes['rgb'], fps=fps,
                       fourcc=p['opencv.rgb_fourcc'])
    ir = StreamConfig('ir', p['opencv.ir_device'], *sizes['ir'], fps=fps,
                      fourcc=p['opencv.ir_fourcc'], ir=True, ir_format=p['opencv.ir_format'],
                      ir_bits=int(p['opencv.ir_bits']))
    return (OpenCVSource(rgb, ir, float(p['opencv.pair_tolerance_s']), log=log),
            DeviceClock())


def device_rig(source: OrbbecSource, rig: Rig, factory: bool) -> tuple[Rig, tuple[str, ...]]:
    """The rig at the device's stream sizes; with ``factory`` the device's own calibration
    (cameras and T_rgb_from_ir; the projector stays the rig's). Returns the notes of what the
    factory calibration had that the models drop."""
    sizes = source.sizes()
    rig = rig.at_resolution(sizes['ir'], sizes['rgb'])
    if not factory:
        return rig, ()
    cal = source.calibration()
    return replace(rig, rgb=cal.rgb, ir=cal.ir,
                   T_rgb_from_ir=cal.T_rgb_from_ir or rig.T_rgb_from_ir), cal.notes


def rig_folder(rig: Rig) -> tempfile.TemporaryDirectory[str]:
    """A temporary folder with ``rig``'s files (what a session copies as its calibration
    when the calibration came from the device)."""
    folder = tempfile.TemporaryDirectory(prefix='stereofas-factory-')
    save_rig(folder.name, rig)
    return folder
