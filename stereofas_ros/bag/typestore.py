"""Message types for bags: the rosbags ROS 2 typestore, QoS profiles from plain names, and the
RIHS01 type hash of a stored message definition."""

from __future__ import annotations

from typing import Any

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from stereofas_ros.errors import BagError

# How ``ros2 bag record`` separates the parts of a concatenated IDL definition.
_IDL_SEPARATOR = '=' * 80 + '\n'
_IDL_PREFIX = _IDL_SEPARATOR + 'IDL: '

_TYPESTORE: Typestore | None = None


def default_typestore() -> Typestore:
    """The rosbags ROS 2 kilted typestore (built once)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_KILTED)
    return _TYPESTORE


def make_qos(reliability: str = 'reliable', durability: str = 'volatile',
             history: str = 'keep_last', depth: int = 10) -> Qos:
    """A rosbags QoS profile (for ``offered_qos_profiles``) from plain names, e.g.
    ``make_qos('best_effort')`` or ``make_qos(durability='transient_local', depth=1)``."""
    try:
        return Qos(
            history=QosHistory[history.upper()],
            depth=int(depth),
            reliability=QosReliability[reliability.upper()],
            durability=QosDurability[durability.upper()],
            deadline=QosTime(0, 0),
            lifespan=QosTime(0, 0),
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=QosTime(0, 0),
            avoid_ros_namespace_conventions=False,
        )
    except (KeyError, AttributeError, TypeError, ValueError):
        raise BagError(
            f'expected QoS names (reliable|best_effort, volatile|transient_local, '
            f'keep_last|keep_all, integer depth), got {reliability!r}, {durability!r}, '
            f'{history!r}, {depth!r}'
        ) from None


def hash_from_msgdef(msgtype: str, msgdef: str) -> str:
    """RIHS01 hash of ``msgtype`` from its (concatenated) .msg or IDL definition text, as
    ``ros2 bag record`` stores it in an MCAP schema. Raises :class:`BagError` for a definition
    that does not parse."""
    try:
        if msgdef.startswith(_IDL_PREFIX):
            typs: dict[str, Any] = {}
            for part in msgdef.split(_IDL_SEPARATOR)[1:]:
                _, idl = part.split('\n', 1)
                typs.update(get_types_from_idl(idl))
        else:
            typs = dict(get_types_from_msg(msgdef, msgtype))
        store = get_typestore(Stores.EMPTY)
        store.register(typs)
        return store.hash_rihs01(msgtype)
    except Exception as exc:  # rosbags raises several parser and typesys errors
        raise BagError(
            f'expected a parseable message definition for {msgtype}, got: {exc}'
        ) from None
