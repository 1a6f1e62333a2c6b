"""T_rgb_from_ir from the latched ``extrinsics/ir_to_rgb`` topic, which several nodes may
publish (the driver's rig, a new calibration from calibration_service): the newest stamp wins.
Used by d2c_aligner and the one-process acquisition."""

from __future__ import annotations

from typing import Any

from stereofas_ros.camera import Extrinsics
from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.conversions import extrinsics_from_transform, stamp_to_ns


class NewestExtrinsics:
    """The newest extrinsics offered so far (``value``, None until one came) and its stamp."""

    def __init__(self, value: Extrinsics | None = None) -> None:
        self.value = value
        self.stamp = -1

    def offer(self, msg: Any) -> str | None:
        """Take a TransformStamped unless an older one; returns why it was refused, or None."""
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp < self.stamp:
            return None
        try:
            self.value = extrinsics_from_transform(msg)
        except StereofasError as exc:
            return f'extrinsics/ir_to_rgb refused: {exc}'
        self.stamp = stamp
        return None
