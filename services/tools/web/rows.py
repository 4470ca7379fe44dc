"""What the page's ``/api/state`` says about each thing it shows: one JSON row per value, with its age and liveness."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.details import RarityStats
from shared.messages import BladeState, Decision, Frame, Heartbeat, Pose, RarityMap

#: how far either side of τ the overlay's heat map reaches, in natural log units of ρ/τ: a cell
#: e² ≈ 7 times denser than τ is as common as the page draws, one 7 times sparser as rare.
RARITY_CLIP = 2.0


@dataclass(frozen=True)
class Timed:
    """A value and when (CLOCK_MONOTONIC seconds) it arrived."""

    value: Any
    mono: float

    def age(self, now: float) -> float:
        return now - self.mono


def frame_row(f: Frame, age: float, stale: float) -> dict[str, Any]:
    return {"seq": f.seq, "camera_id": f.camera_id, "width": f.width, "height": f.height,
            "bytes": len(f.data), "age_s": age, "live": age <= stale}


def decision_row(d: Decision, age: float, stale: float) -> dict[str, Any]:
    return {"seq": d.frame.seq, "stage": d.stage, "action": d.action, "density": d.density, "tau": d.tau,
            "reason": d.reason, "age_s": age, "live": age <= stale}


def blade_row(b: BladeState, age: float, stale: float) -> dict[str, Any]:
    # BladeState comes at ≥ 1 Hz: give it a full period more than a heartbeat before it is stale.
    return {"on": b.on, "reason": b.reason, "latency_ms": b.latency_ms, "seq": b.frame.seq if b.frame else None,
            "age_s": age, "live": age <= max(stale, 1.0) + 1.0}


def pose_row(p: Pose, age: float, stale: float) -> dict[str, Any]:
    """The latest pose; a pose that says how sure it is (the camera's visual one) brings its quality, sd from the start and drift."""
    sd = None if p.covariance is None else (p.covariance[0] + p.covariance[1]) ** 0.5
    return {"x": p.x, "y": p.y, "heading": p.heading, "source": p.source, "seq": p.seq, "age_s": age, "live": age <= stale,
            "quality": p.quality, "sd_m": sd, "drift_sd_m": p.drift_sd_m, "drift_way_m": p.drift_way_m}


def rarity_row(m: RarityMap, age: float, stale: float, held: list[int]) -> dict[str, Any]:
    """The latest rarity map's metadata; ``held``: the frames the page can still load, so whether it can show this one's."""
    rows_, cols = m.density.shape
    return {"seq": m.frame.seq, "camera_id": m.frame.camera_id, "rows": rows_, "cols": cols, "tau": m.tau, "action": m.action,
            "spared_cells": int(m.spared.sum()), "frame_held": m.frame.seq in held, "age_s": age, "live": age <= stale}


def ground_row(r: RarityStats | None) -> dict[str, Any] | None:
    """The rarity map's share of the ground spared this session beside the share it aims at; None without a rarity map.

    ``aim_share`` is None unless τ is a spare share (an operator's tau-share or the settings'); ``off_by`` is
    the session's share less the aim, in points of the share (0.06: six points more spared than aimed at).
    """
    if r is None:
        return None
    off = None if r.session_share is None or r.aim_share is None else r.session_share - r.aim_share
    return {"session_share": r.session_share, "session_cells": r.session_cells, "aim_share": r.aim_share,
            "off_by": off, "tau_rule": r.tau_rule, "share_since_start": r.spared_cell_share}


def rarity_grid(m: RarityMap, clip: float = RARITY_CLIP) -> dict[str, Any]:
    """The map as the page's overlay draws it: how rare each cell is, and which cells are spared.

    Returns:
        ``log_ratio``: (rows, cols) nested lists of log(ρ/τ) per cell, clipped to ±``clip`` and
        rounded to 3 decimals (negative: rarer than τ; the density spares ρ ≤ τ), and ``spared``:
        the same shape, 0/1. Rows run from the far edge of the view to the near one (the image's
        top to its bottom), columns left to right, as in :class:`RarityMap`.
    """
    ratio = np.log(np.maximum(m.density.astype(np.float64), np.finfo(np.float64).tiny) / m.tau)
    return {"capture_ns": m.frame.capture_ns, "clip": clip, "log_ratio": np.round(np.clip(ratio, -clip, clip), 3).tolist(),
            "spared": m.spared.astype(np.uint8).tolist()}


def health_row(hb: Heartbeat | None, age: float | None, alive: bool | None, stale: float) -> dict[str, Any]:
    """One service's row: ``ok``, ``stale`` (heartbeat too old), ``gone`` (no liveliness),
    ``stalled``/other non-running state as its heartbeat says, or ``absent`` (never seen)."""
    row: dict[str, Any] = {"alive": alive, "status": "absent", "heartbeat_age_s": None, "state": None, "queue_depth": None,
                           "drops": None, "rejected": None, "latency_p99_ms": None, "uptime_s": None}
    if hb is not None:
        row |= {"heartbeat_age_s": age, "state": hb.state, "queue_depth": hb.queue_depth,
                "drops": hb.counters.get("dropped", 0), "rejected": hb.counters.get("rejected", 0),
                "latency_p99_ms": hb.latency_ms.get("p99"), "uptime_s": hb.uptime_s}
    if alive is False:
        row["status"] = "gone"
    elif hb is None:
        row["status"] = "absent" if alive is None else "stale"
    elif age > stale:
        row["status"] = "stale"
    elif hb.state != "running":
        row["status"] = hb.state
    else:
        row["status"] = "ok"
    return row
