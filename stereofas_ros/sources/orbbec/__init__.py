"""Orbbec structured-light modules through the Orbbec SDK v2 (pyorbbecsdk2, the optional
``orbbec`` extra): live devices and the SDK's own recordings (.bag), the factory calibration,
the device's depth. The SDK is imported only when a source opens."""

from stereofas_ros.sources.orbbec.bagcheck import BagSummary, check_bag
from stereofas_ros.sources.orbbec.calibration import camera_model, extrinsics_from_mm
from stereofas_ros.sources.orbbec.convert import colour_image, depth_image, ir_image
from stereofas_ros.sources.orbbec.sdk import (
    INSTALL_HINT,
    SdkContext,
    import_sdk,
    open_context,
    safe_config,
)
from stereofas_ros.sources.orbbec.source import PLAYBACK_LASER, OrbbecConfig, OrbbecSource

__all__ = [
    'INSTALL_HINT', 'PLAYBACK_LASER', 'BagSummary', 'OrbbecConfig', 'OrbbecSource',
    'SdkContext', 'camera_model', 'check_bag', 'colour_image', 'depth_image',
    'extrinsics_from_mm', 'import_sdk', 'ir_image', 'open_context', 'safe_config',
]
