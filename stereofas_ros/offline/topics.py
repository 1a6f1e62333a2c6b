"""The stereofas topics of a bag: relative name -> the bag's topic, per camera namespace."""

from __future__ import annotations

from collections.abc import Mapping

from stereofas_ros.contract import (
    KNOWN_TOPICS,
    topic_type,
)
from stereofas_ros.errors import BagError


def camera_topics(topics: Mapping[str, str], namespace: str | None = None) -> dict[str, str]:
    """Relative name (``rgb/image_raw`` ...) -> the bag's topic, for one camera namespace.

    topics: the bag's topic -> message type. namespace: e.g. ``/camera``; None picks the
    namespace that holds the most of :data:`KNOWN_TOPICS` (an error when two tie). Topics of
    an unexpected type are left out.
    """
    def matches(ns: str) -> dict[str, str]:
        out = {}
        for rel in KNOWN_TOPICS:
            full = f'{ns}/{rel}'
            if topics.get(full) == topic_type(rel):
                out[rel] = full
        return out

    if namespace is not None:
        ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
        found = matches(ns)
        if not found:
            raise BagError(f'expected stereofas topics under {ns or "/"} in the bag, got'
                           f' {sorted(topics)}')
        return found
    candidates = {t[:-len(rel) - 1] for t in topics for rel in KNOWN_TOPICS
                  if t.endswith('/' + rel)}
    scored = sorted(((len(matches(ns)), ns) for ns in candidates), reverse=True)
    if not scored:
        return {}
    if len(scored) > 1 and scored[1][0] == scored[0][0] and scored[0][0] > 0:
        raise BagError(f'expected one camera namespace in the bag, got {scored[0][1]} and'
                       f' {scored[1][1]} (choose one with --namespace)')
    return matches(scored[0][1])
