"""The live views the page shows, from the newest serialized Image of each topic: RGB, IR,
depth colour-mapped with its scale, and the aligned RGB + IR + depth overlay; each a JPEG.

Decoding happens here, at the view rate, never in the subscription callback (which only
keeps the newest bytes)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from stereofas_ros.contract import IMAGE, IR_BITS
from stereofas_ros.offline import colorize_depth, decode, depth_range_mm
from stereofas_ros.pipeline import image_array

# view -> the topics (relative to the camera namespace) it is drawn from
VIEWS: dict[str, tuple[str, ...]] = {
    'rgb': ('rgb/image_raw',),
    'ir': ('ir/image_raw',),
    'depth': ('depth/image_raw',),
    'overlay': ('aligned/rgbi/image_raw', 'aligned/depth/image_raw'),
}
VIEW_TOPICS = tuple(dict.fromkeys(t for ts in VIEWS.values() for t in ts))
SCALE_H = 28  # px, the depth scale strip under the depth view
JPEG_QUALITY = 80
VIEW_WIDTH = 480  # px: views are drawn this wide at most (a page shows them in two columns)


def decode_image(raw: bytes) -> np.ndarray:
    """A serialized sensor_msgs/Image -> its pixels (see ``pipeline.image_array``)."""
    return image_array(decode(raw, IMAGE))


def to_gray8(img: np.ndarray) -> np.ndarray:
    """IR (mono8, or mono16 with 10-bit values) -> uint8."""
    if img.dtype == np.uint16:
        shift = IR_BITS - 8 if int(img.max(initial=0)) < (1 << IR_BITS) else 8
        return np.minimum(img >> shift, 255).astype(np.uint8)
    return img


def depth_scale(lo: int, hi: int, width: int) -> np.ndarray:
    """(SCALE_H, width, 3) RGB: the colour ramp from ``lo`` to ``hi`` mm, labelled."""
    ramp = np.linspace(lo, hi, width).astype(np.uint16)[None, :].repeat(SCALE_H - 14, 0)
    strip = np.zeros((SCALE_H, width, 3), np.uint8)
    strip[:SCALE_H - 14] = colorize_depth(np.maximum(ramp, 1), lo, hi)
    for text, x in ((f'{lo} mm', 2), (f'{hi} mm', width - 60)):
        cv2.putText(strip, text, (max(0, x), SCALE_H - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 1, cv2.LINE_AA)
    return strip


def depth_view(depth_mm: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    lo, hi = depth_range_mm(depth_mm)
    img = colorize_depth(depth_mm, lo, hi)
    return np.vstack([img, depth_scale(lo, hi, img.shape[1])]), (lo, hi)


def overlay_view(rgbi: np.ndarray, depth_mm: np.ndarray | None) -> np.ndarray:
    """RGB with the aligned IR as brightness detail and the aligned depth in colour."""
    rgb = np.ascontiguousarray(rgbi[..., :3])
    ir = cv2.cvtColor(np.ascontiguousarray(rgbi[..., 3]), cv2.COLOR_GRAY2RGB)
    out = cv2.addWeighted(rgb, 0.6, ir, 0.4, 0.0)
    if depth_mm is not None and depth_mm.shape == rgbi.shape[:2]:
        lo, hi = depth_range_mm(depth_mm)
        blended = cv2.addWeighted(out, 0.55, colorize_depth(depth_mm, lo, hi), 0.45, 0.0)
        np.copyto(out, blended, where=(depth_mm > 0)[..., None])
    return out


def shrink(img: np.ndarray, width: int, exact: bool = False) -> np.ndarray:
    """``img`` scaled down to ``width`` px (area average; ``exact``: nearest pixel, for
    depth, where averaging would mix invalid 0 into its neighbours)."""
    h, w = img.shape[:2]
    if w <= width:
        return img
    size = (width, max(1, round(h * width / w)))
    return cv2.resize(np.ascontiguousarray(img), size,
                      interpolation=cv2.INTER_NEAREST if exact else cv2.INTER_AREA)


def render_view(view: str, arrays: Mapping[str, np.ndarray], width: int = VIEW_WIDTH
                ) -> np.ndarray | None:
    """The RGB image of ``view`` from decoded topic images, at most ``width`` px wide (drawn
    after scaling down: the cost follows the view, not the sensor); None: no input."""
    need = VIEWS[view]
    if need[0] not in arrays:
        return None
    img = shrink(arrays[need[0]], width, exact=view == 'depth')
    if view == 'rgb':
        return img[..., :3]
    if view == 'ir':
        return cv2.cvtColor(to_gray8(img), cv2.COLOR_GRAY2RGB)
    if view == 'depth':
        return depth_view(img)[0]
    depth = arrays.get(need[1])
    return overlay_view(img, None if depth is None else shrink(depth, width, exact=True))


def encode_jpeg(rgb: np.ndarray) -> bytes:
    """RGB uint8 -> JPEG bytes."""
    ok, buf = cv2.imencode('.jpg', cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError('JPEG encoding failed')
    return bytes(buf)


def decode_all(raw: Mapping[str, bytes]) -> dict[str, Any]:
    """topic -> pixels for every topic given (an undecodable one is left out)."""
    out: dict[str, Any] = {}
    for topic, data in raw.items():
        try:
            out[topic] = decode_image(data)
        except Exception:  # noqa: BLE001 - a bad message only blanks its view
            continue
    return out
