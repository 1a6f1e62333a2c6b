"""What the live pipeline nodes run with: the stage parameters of the speckle_depth and
d2c_aligner nodes, read over their parameter services and kept current from
``/parameter_events``. The recorder stores them in session.yaml, so that ``stereofas process``
can run a session again exactly as it ran live.
"""

from __future__ import annotations

from dataclasses import fields
from functools import partial
from typing import Any

from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from stereofas_ros.depth import MatcherConfig
from stereofas_ros.pipeline import AlignParams

# stage name -> (the dataclass whose fields the node declares, fields it does not declare)
STAGES: dict[str, tuple[type, tuple[str, ...]]] = {
    'depth': (MatcherConfig, ('prefilter', 'subpixel')),
    'align': (AlignParams, ()),
}


def _full_name(node: Node, name: str) -> str:
    if name.startswith('/'):
        return name
    ns = node.get_namespace().rstrip('/')
    return f'{ns}/{name}'


class PipelineWatch:
    """The stage parameters of the pipeline nodes named ``nodes`` (stage -> node name,
    relative to ``node``'s namespace or absolute), as far as they are known."""

    def __init__(self, node: Node, nodes: dict[str, str]) -> None:
        self.node = node
        self.names = {stage: _full_name(node, n) for stage, n in nodes.items() if n}
        self.values: dict[str, dict[str, Any]] = {}
        self.changes: list[dict[str, Any]] = []
        self._clients: dict[str, AsyncParameterClient] = {}
        self._pending: set[str] = set()
        node.create_subscription(ParameterEvent, '/parameter_events', self._on_event, 10)

    def _wanted(self, stage: str) -> list[str]:
        cls, skip = STAGES[stage]
        return [f.name for f in fields(cls) if f.name not in skip]

    def poll(self) -> None:
        """Ask every pipeline node that is running and not yet read (call it periodically)."""
        running = {f'{ns.rstrip("/")}/{n}' for n, ns in
                   self.node.get_node_names_and_namespaces()}
        for stage, full in self.names.items():
            if stage in self.values or stage in self._pending or full not in running:
                continue
            client = self._clients.get(stage)
            if client is None:
                client = self._clients[stage] = AsyncParameterClient(self.node, full)
            if not client.services_are_ready():
                continue
            self._pending.add(stage)
            client.get_parameters(self._wanted(stage), callback=partial(self._on_values, stage))

    def _on_values(self, stage: str, future: Any) -> None:
        self._pending.discard(stage)
        try:
            response = future.result()
        except Exception as exc:  # noqa: BLE001 - the node went away: ask again later
            self.node.get_logger().warning(f'parameters of {self.names[stage]} not read: {exc}',
                                           throttle_duration_sec=10.0)
            return
        if response is None or len(response.values) != len(self._wanted(stage)):
            return
        self.values[stage] = {n: parameter_value_to_python(v)
                              for n, v in zip(self._wanted(stage), response.values, strict=True)}

    def _on_event(self, event: ParameterEvent) -> None:
        for stage, full in self.names.items():
            if event.node != full or stage not in self.values:
                continue
            wanted = set(self._wanted(stage))
            for p in (*event.new_parameters, *event.changed_parameters):
                if p.name in wanted:
                    value = parameter_value_to_python(p.value)
                    if self.values[stage].get(p.name) != value:
                        self.values[stage][p.name] = value
                        self.changes.append({'node': full, 'name': p.name, 'value': value,
                                             'time_ns': self.node.get_clock().now().nanoseconds})

    def params(self) -> dict[str, dict[str, Any]]:
        """{'depth': {...}, 'align': {...}}: the stages whose node was read."""
        return {stage: dict(v) for stage, v in self.values.items()}

    def forget(self, stage: str) -> None:
        """Read a node again at the next poll (it restarted)."""
        self.values.pop(stage, None)
