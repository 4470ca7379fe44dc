"""What the router refused, told to the person at the page: who, what, and what to do about it.

A refused client sees only silence, and a bare count ("rej. 154") does not say whether to
worry. The page asks ``router/stats`` while the router's heartbeat counts refusals and shows each
kind (:class:`shared.details.RouterRefusal`) with who sent it, what it tried and what to do. A
normal run has none (every biomow program only does what its rule allows; zenoh's evaluation of a
declared key is not counted, :mod:`services.router.refusals`), so any that shows is a real one.
"""

from __future__ import annotations

from typing import Any

import zenoh

from shared.codec import DecodeError, decode
from shared.details import RouterRefusal, RouterStats
from shared.keys import Keys
from shared.messages import Stats

#: kinds of refusal the page lists at most (the router's stats give the most frequent first).
SHOWN = 5
#: the watching identities: they may look, never act on the robot.
WATCHERS = ("operator", "observer")


def refused(beat: Any) -> int:
    """How many messages the router's heartbeat says it refused (0 without one)."""
    return int(beat.value.counters.get("rejected", 0)) if beat is not None else 0


def ask_router(session: zenoh.Session, keys: Keys, robot_id: str, timeout: float) -> list[dict[str, Any]] | None:
    """The router's refusals, explained (:func:`explain`); None when it does not answer."""
    try:
        replies = list(session.get(keys.stats("router"), timeout=timeout))
    except zenoh.ZError:
        return None
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            stats = decode(reply.ok.payload.to_bytes(), Stats)
        except DecodeError:
            continue
        if isinstance(stats.detail, RouterStats):
            return [explain(r, robot_id) for r in stats.detail.refused[:SHOWN]]
    return None


def explain(refusal: RouterRefusal, robot_id: str) -> dict[str, Any]:
    """One kind of refusal as the page shows it: ``who``, ``what``, ``todo`` and how often (``count``)."""
    who, what = refusal.identity, f"{refusal.action} on {refusal.key}"
    robot, _, role = who.partition(".")
    if refusal.action == "tls":
        who, what = "a program without this robot's certificate", f"a TLS handshake ({refusal.key})"
        todo = ("nothing reached the bus. If it is one of yours, give it this robot's credentials (biomow certs); "
                "else something on the board or its network is trying to connect.")
    elif robot != robot_id:
        todo = (f"{who} is not one of {robot_id}'s identities: the access control keeps it to its own robot's keys. "
                "If it is a fleet depot or another robot, check its rules (docs/security.md); else find who holds that certificate.")
    elif role in WATCHERS:
        todo = (f"a page or tool watching as {who} tried what only a service may do; the router stopped it and the "
                "mower is unaffected. Use the controls (the operator's) instead of putting on the bus.")
    else:
        todo = (f"{who} is a biomow program, and its rule does not allow this: the program and its access control "
                "disagree (an old credentials folder or a bug). Recreate the credentials (biomow certs) and restart; "
                "if it stays, report it with the router's log.")
    return {"who": who, "what": what, "count": refusal.count, "todo": todo}
