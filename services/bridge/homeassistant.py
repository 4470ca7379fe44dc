"""Home Assistant's MQTT discovery for one biomow robot: what the gardener sees and may change. Pure: no I/O.

Each entity is announced, retained, on ``<discovery_prefix>/<component>/<node_id>/<object_id>/config``
(Home Assistant's single-component discovery), all on one device, all available only while the
bridge's availability topic says ``online`` (its MQTT will says ``offline``). Their values come
from one retained JSON state topic. The two controls publish to command topics that the bridge
turns into the ``density/control`` commands ``biomow web`` sends: ``mow`` (end patrol) and
``tau-share`` (the spare share), validated by :class:`~shared.messages.Command` itself.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from shared.messages import Command

END_PATROL_PRESS = "PRESS"
#: the spare share a gardener may choose, in percent (Command takes 0 < share < 1).
SHARE_MIN, SHARE_MAX = 1, 90


@dataclass(frozen=True)
class Topics:
    """The MQTT topics of one robot's Home Assistant device."""

    robot_id: str
    discovery_prefix: str = "homeassistant"
    node_id: str | None = None

    @property
    def node(self) -> str:
        return self.node_id or f"biomow_{self.robot_id}"

    @property
    def base(self) -> str:
        return f"biomow/{self.robot_id}"

    @property
    def state(self) -> str:
        return f"{self.base}/state"

    @property
    def availability(self) -> str:
        return f"{self.base}/bridge/availability"

    @property
    def end_patrol(self) -> str:
        return f"{self.base}/cmd/end_patrol"

    @property
    def spare_share(self) -> str:
        return f"{self.base}/cmd/spare_share"

    @property
    def result(self) -> str:
        return f"{self.base}/cmd/result"

    @property
    def birth(self) -> str:
        """Home Assistant says ``online`` here when it (re)starts: the configs are sent again."""
        return f"{self.discovery_prefix}/status"

    def config(self, component: str, object_id: str) -> str:
        return f"{self.discovery_prefix}/{component}/{self.node}/{object_id}/config"


def discovery(topics: Topics, services: list[str], controls: bool, version: str) -> list[tuple[str, dict[str, Any]]]:
    """Every (config topic, payload) to publish retained; ``services``: one health sensor each."""
    device = {"identifiers": [topics.node], "name": f"biomow {topics.robot_id}", "manufacturer": "biomow",
              "model": "biodiversity-aware mowing", "sw_version": version}
    common = {"availability_topic": topics.availability, "payload_available": "online", "payload_not_available": "offline",
              "device": device, "origin": {"name": "biomow", "sw_version": version}}

    def entity(component: str, object_id: str, name: str, **fields: Any) -> tuple[str, dict[str, Any]]:
        return topics.config(component, object_id), {"name": name, "unique_id": f"{topics.node}_{object_id}", **common, **fields}

    state = {"state_topic": topics.state}
    out = [
        entity("binary_sensor", "blade", "Blade", **state, device_class="running",
               value_template="{{ 'ON' if value_json.blade_on else 'OFF' }}", icon="mdi:saw-blade"),
        entity("sensor", "blade_reason", "Blade reason", **state, value_template="{{ value_json.blade_reason }}",
               entity_category="diagnostic"),
        entity("sensor", "spared_share", "Spared share (frame decisions)", **state, unit_of_measurement="%", state_class="measurement",
               value_template="{{ value_json.spared_pct }}", icon="mdi:flower"),
        entity("sensor", "sigma_d", "Lawn diversity σ_D", **state, state_class="measurement",
               value_template="{{ value_json.sigma_d }}", icon="mdi:chart-bell-curve"),
        entity("sensor", "stage", "Stage", **state, value_template="{{ value_json.stage }}", icon="mdi:map-marker-path"),
        entity("sensor", "mower_state", "Mower state", **state, value_template="{{ value_json.mower_state }}",
               entity_category="diagnostic"),
    ]
    for service in services:
        out.append(entity("binary_sensor", f"{service}_health", f"{service.capitalize()} healthy", **state,
                          device_class="running", entity_category="diagnostic",
                          value_template=f"{{{{ 'ON' if value_json.health.{service} else 'OFF' }}}}"))
    if controls:
        out.append(entity("button", "end_patrol", "End patrol", command_topic=topics.end_patrol,
                          payload_press=END_PATROL_PRESS, icon="mdi:flag-checkered"))
        out.append(entity("number", "spare_share_setting", "Spare share", command_topic=topics.spare_share, **state,
                          value_template="{{ value_json.tau_share_pct }}", min=SHARE_MIN, max=SHARE_MAX, step=1,
                          unit_of_measurement="%", mode="slider", icon="mdi:flower-tulip"))
    return out


def control_configs(topics: Topics) -> list[str]:
    """The controls' config topics: cleared (an empty retained payload) when controls are off."""
    return [topics.config("button", "end_patrol"), topics.config("number", "spare_share_setting")]


def command(topics: Topics, topic: str, payload: bytes) -> Command:
    """A Home Assistant control message → the density/control command it asks for.

    Raises:
        ValueError: not a control topic, or a payload that is no valid command (the message says why).
    """
    text = payload.decode("utf-8", "replace").strip()
    if topic == topics.end_patrol:
        if text != END_PATROL_PRESS:
            raise ValueError(f"end patrol takes {END_PATROL_PRESS!r}, got {text[:40]!r}")
        return Command(op="mow")
    if topic == topics.spare_share:
        try:
            percent = float(text)
        except ValueError:
            raise ValueError(f"the spare share is a number of percent, got {text[:40]!r}") from None
        if not SHARE_MIN <= percent <= SHARE_MAX:
            raise ValueError(f"the spare share must be {SHARE_MIN}–{SHARE_MAX} %, got {percent:g}")
        try:
            return Command(op="tau-share", share=percent / 100)
        except ValidationError as exc:
            raise ValueError(exc.errors()[0]["msg"]) from None
    raise ValueError(f"{topic} is no control of this robot")


def result(op: str, ok: bool, message: str) -> str:
    return json.dumps({"op": op, "ok": ok, "message": message})
