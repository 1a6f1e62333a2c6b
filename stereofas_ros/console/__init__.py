"""The operator console (pure: no ROS here): the session form checked by the recorder's
validator, the campaign protocol and its walk, the live views as JPEG, the quality hints,
today's sessions and their previews, and the aiohttp app that serves the page
(``ros.console_bridge`` is its ROS side, ``nodes.console`` runs both)."""

from stereofas_ros.console.app import make_app
from stereofas_ros.console.backend import ConsoleBackend
from stereofas_ros.console.form import FIELDS, FormResult, check_form, form_schema
from stereofas_ros.console.hints import frame_hints, from_quality, simple_hints
from stereofas_ros.console.live import LiveStats, LiveViews
from stereofas_ros.console.previews import PreviewCache
from stereofas_ros.console.protocol import Protocol, Step, load_protocol, parse_protocol
from stereofas_ros.console.sessions import (
    SessionIndex,
    finished_metadata,
    list_sessions,
    session_folder_in,
    session_record,
)
from stereofas_ros.console.state import Console, Recording
from stereofas_ros.console.status import status_row, status_rows
from stereofas_ros.console.views import (
    VIEW_TOPICS,
    VIEWS,
    decode_image,
    depth_view,
    encode_jpeg,
    overlay_view,
    render_view,
)

__all__ = [
    'FIELDS',
    'VIEWS',
    'VIEW_TOPICS',
    'Console',
    'ConsoleBackend',
    'FormResult',
    'LiveStats',
    'LiveViews',
    'PreviewCache',
    'Protocol',
    'Recording',
    'SessionIndex',
    'Step',
    'check_form',
    'decode_image',
    'depth_view',
    'encode_jpeg',
    'finished_metadata',
    'form_schema',
    'frame_hints',
    'from_quality',
    'list_sessions',
    'load_protocol',
    'make_app',
    'overlay_view',
    'parse_protocol',
    'render_view',
    'session_folder_in',
    'session_record',
    'simple_hints',
    'status_row',
    'status_rows',
]
