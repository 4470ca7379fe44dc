"""Roles → zenoh ``access_control`` (rules × subjects × policies) for one router (ARCHITECTURE §2).

The router checks every message a face sends (ingress) and every message it forwards to a face
(egress) against the subject that face authenticated as: a certificate's common name (TLS) or a
user name (``transport.auth.usrpwd``). Everything is denied unless a rule below allows it, so
what this module leaves out is refused. Per robot ``R`` (keys ``biomow/R/...``):

========== ===================================================================================
role       may
========== ===================================================================================
camera     put ``camera/frame``, ``camera/model`` and ``localisation/pose`` (its visual pose, or the sim source's); subscribe ``blade/state``
embedder   subscribe ``camera/frame``; put ``embedder/embedding``
localiser  put ``localisation/pose`` (a robot's own localisation, e.g. RTK or odometry)
density    subscribe ``embedder/embedding``, ``camera/model`` and ``localisation/pose``; put ``density/decision`` and ``density/rarity``; serve ``density/control``
actuator   subscribe ``density/decision``, ``density/rarity``, ``localisation/pose``, ``mower/state`` and every heartbeat;
           watch liveliness; put ``blade/state``
recorder   subscribe ``biomow/R/**``
operator   subscribe, watch liveliness and query everything under ``biomow/R/`` (control included)
observer   subscribe and watch everything under ``biomow/R/``; query ``*/stats`` only
replay     put and subscribe ``camera/frame``, ``camera/model`` and ``localisation/pose`` (a recorded drive in
           place of the camera, and a check that it passed); watch liveliness; declare
           ``replay/alive``. Never a decision, embedding, blade state, heartbeat or service token
bridge     ``biomow bridge`` (a mower stack over MQTT): put ``localisation/pose`` and ``mower/state``;
           subscribe ``blade/state`` and every heartbeat; watch liveliness; query ``density/stats`` and
           ``density/control`` (Home Assistant's end patrol and spare share). Never a decision or blade state
router     another router (a depot, or a robot's router at the depot): see :func:`_router_grants`;
           nothing at all at the router it is itself
========== ===================================================================================

Every service also puts its own ``<service>/heartbeat``, declares its own ``<service>/alive``
token and serves its own ``<service>/stats`` — and no other service's. An identity scoped to
``*`` (a depot's observer) gets its role's grants on ``biomow/*/...`` instead of one robot.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from shared.security.pki import ALL_ROBOTS, Identity

Subjects = Literal["cert", "username"]

#: zenoh ACL message kinds, grouped by what a role does with a key (always within its robots).
GRANTS: dict[str, dict[str, list[str]]] = {
    # reads samples: declares a subscriber (in), receives puts (out)
    "subscribe": {"ingress": ["declare_subscriber"], "egress": ["put", "delete"]},
    # writes samples
    "publish": {"ingress": ["put", "delete"], "egress": []},
    # asks queryables: queries (in), gets replies (out)
    "query": {"ingress": ["query"], "egress": ["reply"]},
    # answers queries: declares a queryable and replies (in)
    "serve": {"ingress": ["declare_queryable", "reply"], "egress": []},
    # declares liveliness tokens (in)
    "token": {"ingress": ["liveliness_token"], "egress": []},
    # watches liveliness: subscribes / queries tokens (in), receives tokens (out)
    "watch": {"ingress": ["declare_liveliness_subscriber", "liveliness_query"], "egress": ["liveliness_token"]},
    # a depot's router asking on behalf of its fleet-wide readers (in)
    "interest": {"ingress": ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"], "egress": []},
}
#: what the router tells every admitted face about others' interest, on any biomow key. A rule
#: applies only to messages whose key it includes, so a depot tap's ``biomow/**`` subscription
#: or an observer's ``*/stats`` query would never reach a publisher or queryable under a
#: narrower rule; who may *send* a query or a sample is decided on ingress.
METADATA = ["declare_subscriber", "declare_queryable", "query", "declare_liveliness_subscriber", "liveliness_query"]
EVERY_ROBOT = "biomow/**"


@dataclass(frozen=True)
class Grant:
    """One kind of access (a :data:`GRANTS` key) on key expressions relative to ``biomow/<robot>/``.

    ``absolute`` keys are used as they are (a depot's interest in ``biomow/**``).
    """

    kind: str
    keys: tuple[str, ...]
    absolute: bool = False


def _own(service: str) -> list[Grant]:
    """What every service does under its own name: heartbeat, liveliness token, stats queryable."""
    return [Grant("publish", (f"{service}/heartbeat",)), Grant("token", (f"{service}/alive",)), Grant("serve", (f"{service}/stats",))]


ROLE_GRANTS: dict[str, list[Grant]] = {
    "camera": [
        *_own("camera"), Grant("publish", ("camera/frame", "camera/model", "localisation/pose")), Grant("subscribe", ("blade/state",)),
    ],
    "localiser": [Grant("publish", ("localisation/pose",))],
    "embedder": [*_own("embedder"), Grant("subscribe", ("camera/frame",)), Grant("publish", ("embedder/embedding",))],
    "density": [
        *_own("density"),
        Grant("subscribe", ("embedder/embedding", "camera/model", "localisation/pose")),
        Grant("publish", ("density/decision", "density/rarity")),
        Grant("serve", ("density/control",)),
    ],
    "actuator": [
        *_own("actuator"),
        Grant("subscribe", ("density/decision", "density/rarity", "localisation/pose", "mower/state", "*/heartbeat")),
        Grant("watch", ("*/alive",)),
        Grant("publish", ("blade/state",)),
    ],
    "recorder": [*_own("recorder"), Grant("subscribe", ("**",))],
    "operator": [Grant("subscribe", ("**",)), Grant("watch", ("**",)), Grant("query", ("**",))],
    "observer": [Grant("subscribe", ("**",)), Grant("watch", ("**",)), Grant("query", ("*/stats",))],
    # `biomow replay`: recorded data only where it cannot command the blade directly. Its own
    # frames and poses it may also read, so a second session can confirm they passed; its own
    # token and liveliness let it prove that no actuator is alive before replaying decisions.
    "replay": [
        Grant("publish", ("camera/frame", "camera/model", "localisation/pose")),
        Grant("subscribe", ("camera/frame", "camera/model", "localisation/pose")),
        Grant("watch", ("*/alive",)),
        Grant("token", ("replay/alive",)),
    ],
    # `biomow bridge openmower`: the mower's pose and state in, the blade state and health out to
    # the mower stack and Home Assistant; its controls are density/control's, as an operator's.
    "bridge": [
        *_own("bridge"),
        Grant("publish", ("localisation/pose", "mower/state")),
        Grant("subscribe", ("blade/state", "*/heartbeat")),
        Grant("watch", ("*/alive",)),
        Grant("query", ("density/stats", "density/control")),
    ],
}


def _router_grants(peer: Identity, own_robots: list[str]) -> list[Grant]:
    """What another router (``peer``) may do through this one.

    A robot's router at the depot carries that robot's services: it may do under its robot's
    keys what they may (publish, serve, declare tokens) and read what the depot's operators and
    observers ask of it. The depot's router at a robot carries the depot's readers and
    operators: it may read and query that robot's keys, never put on them — so no other robot,
    whatever the depot forwards, can write this robot's keys.
    """
    everything = ("**",)
    reads = [Grant("subscribe", everything), Grant("watch", everything), Grant("query", everything)]
    if peer.fleet_wide and ALL_ROBOTS not in own_robots:
        return [*reads, Grant("interest", (EVERY_ROBOT,), absolute=True)]
    return [*reads, Grant("publish", everything), Grant("serve", everything), Grant("token", everything)]


def _prefixes(robots: Iterable[str]) -> list[str]:
    return ["biomow/*" if robot == ALL_ROBOTS else f"biomow/{robot}" for robot in robots]


def access_control(identities: Iterable[Identity], robots: list[str], own: str, subjects: Subjects = "cert") -> dict[str, Any]:
    """The ``access_control`` object for the router ``own`` serving ``robots`` (``["*"]`` for a depot).

    Args:
        identities: everyone in the registry; those whose robots do not meet ``robots`` get
            nothing (another robot's identities are denied here).
        robots: the robot ids this router carries.
        own: this router's identity. It gets nothing here: its grants are for the link from it
            to another router, and a client holding its key must not act as a service at its
            own router (a robot router's grants at the depot include putting decisions).
        subjects: match identities by certificate common name (TLS) or by user name (usrpwd).

    Returns:
        A JSON-ready dict for zenoh's ``access_control`` setting, default deny.
    """
    rules: list[dict[str, Any]] = []
    subject_list: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    field = "cert_common_names" if subjects == "cert" else "usernames"
    for ident in identities:
        scope = _scope(ident.robots, robots)
        if not scope or ident.name == own:
            continue
        grants = _router_grants(ident, robots) if ident.role == "router" else ROLE_GRANTS[ident.role]
        ids = []
        for n, grant in enumerate(grants):
            keys = list(grant.keys) if grant.absolute else [_join(prefix, key) for prefix in _prefixes(scope) for key in grant.keys]
            for flow, messages in GRANTS[grant.kind].items():
                if not messages:
                    continue
                rule_id = f"{ident.name}/{n}-{grant.kind}-{flow}"
                rules.append({"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys})
                ids.append(rule_id)
        rule_id = f"{ident.name}/metadata-egress"
        rules.append({"id": rule_id, "permission": "allow", "flows": ["egress"], "messages": METADATA, "key_exprs": [EVERY_ROBOT]})
        ids.append(rule_id)
        subject_list.append({"id": ident.name, field: [ident.name]})
        policies.append({"id": ident.name, "rules": ids, "subjects": [ident.name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subject_list, "policies": policies}


def _join(prefix: str, key: str) -> str:
    # ACL rules match only messages whose key they include: a depot's `biomow/**` subscription
    # is not included in `biomow/*/**`, so the fleet-wide "everything" is `biomow/**`.
    return EVERY_ROBOT if (prefix, key) == ("biomow/*", "**") else f"{prefix}/{key}"


def _scope(granted: list[str], served: list[str]) -> list[str]:
    """The robots an identity acts for at a router serving ``served``."""
    if ALL_ROBOTS in granted:
        return list(served)
    if ALL_ROBOTS in served:
        return list(granted)
    return [robot for robot in granted if robot in served]
