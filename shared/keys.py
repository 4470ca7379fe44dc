"""Every key expression of the bus, built in one place (ARCHITECTURE §2)."""

from __future__ import annotations

import re
from dataclasses import dataclass

#: the pipeline services, in the order a frame flows through them (the recorder, which keeps what
#: they all publish, last); each publishes under ``biomow/<robot_id>/<service>/`` and has its own
#: settings file. The router is no pipeline stage: shared.launcher.START_ORDER adds it and orders
#: them all for starting.
SERVICES = ("camera", "embedder", "density", "actuator", "recorder")
#: identifiers (robot, camera, service, file prefix) are also key-expression chunks: keep them plain.
IDENT = r"^[A-Za-z0-9_\-]{1,64}$"
_IDENT = re.compile(IDENT)


def check_ident(value: str, what: str) -> str:
    """Refuse ids that would break key expressions (``/``, ``*``, ``$``, spaces, empty)."""
    if not _IDENT.match(value):
        raise ValueError(f"{what} {value!r} must be 1–64 characters of letters, digits, '_' or '-'")
    return value


@dataclass(frozen=True)
class Keys:
    """Key expressions under ``biomow/<robot_id>/``."""

    robot_id: str = "mower"

    def __post_init__(self) -> None:
        check_ident(self.robot_id, "robot_id")

    @property
    def root(self) -> str:
        return f"biomow/{self.robot_id}"

    @property
    def everything(self) -> str:
        return f"{self.root}/**"

    @property
    def frame(self) -> str:
        return f"{self.root}/camera/frame"

    @property
    def camera_model(self) -> str:
        """The camera describing itself (CameraInfo: frame size, camera model), after its first frame and ~1 Hz."""
        return f"{self.root}/camera/model"

    @property
    def embedding(self) -> str:
        return f"{self.root}/embedder/embedding"

    @property
    def decision(self) -> str:
        return f"{self.root}/density/decision"

    @property
    def rarity(self) -> str:
        """Each mow-stage view's rarity map, just before its decision (density, with patches on)."""
        return f"{self.root}/density/rarity"

    @property
    def pose(self) -> str:
        """Robot poses, from whatever localises it (the sim camera source, a localiser)."""
        return f"{self.root}/localisation/pose"

    @property
    def mower_state(self) -> str:
        """The mower stack's own state (docked, charging, emergency, mowing), from a bridge."""
        return f"{self.root}/mower/state"

    @property
    def blade_state(self) -> str:
        return f"{self.root}/blade/state"

    @property
    def density_control(self) -> str:
        return f"{self.root}/density/control"

    @property
    def density_stats(self) -> str:
        return self.stats("density")

    def heartbeat(self, service: str) -> str:
        return f"{self.root}/{check_ident(service, 'service')}/heartbeat"

    def alive(self, service: str) -> str:
        return f"{self.root}/{check_ident(service, 'service')}/alive"

    def stats(self, service: str) -> str:
        return f"{self.root}/{check_ident(service, 'service')}/stats"

    def resolve(self, key: str) -> str:
        """A user-typed key: absolute (``biomow/...``) as is, else relative to this robot."""
        key = key.strip().strip("/")
        if not key:
            raise ValueError("empty key expression")
        return key if key.startswith("biomow/") else f"{self.root}/{key}"
