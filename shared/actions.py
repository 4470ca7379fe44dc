"""The method's vocabulary, shared by the density core and the bus: the two stages and the two actions.

Patrol learns the lawn with the blades off; mow judges each frame (paper §III). An action is what
the density says about one frame: mow (common here) or spare (rare here).
"""

from typing import Literal

Stage = Literal["patrol", "mow"]
Action = Literal["mow", "spare"]

#: why the blade is in its state; every reason the actuator's rule or loop can give is listed.
BladeReason = Literal[
    "decision", "deadman", "stale", "patrol", "startup", "shutdown", "fault", "liveliness", "heartbeat",
    "malformed", "spare", "holdoff", "chatter", "watchdog", "mower", "spot", "ground",
]
