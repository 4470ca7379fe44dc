"""How the bank follows the lawn after each mow-stage decision (ARCHITECTURE §4).

A policy only *plans*; :class:`~shared.density.bank.MemoryBank` carries the plan out, so the rules
can be read and tested without a bank.

* ``replace-oldest`` (paper text: "the new embedding f_t is replacing the older one"): every
  mow-stage embedding is stored after its decision, whatever the action. While the bank holds
  fewer than ``limit`` points it is appended; at ``limit`` it overwrites the oldest point (the
  smallest insertion id), a FIFO ring. ``limit`` is the patrol size (``window="patrol"``, the
  default, so the bank keeps the size τ was calibrated on) or ``capacity``.
* ``mow-removes-nearest`` (authors' code): on *mow* the new embedding is not stored and its
  nearest neighbour is deleted (the patch is cut, so its look-alike in the bank goes too); on
  *spare* the new embedding is stored. Bounded here, unlike in their code: at ``capacity`` a
  stored point overwrites the oldest, and a deletion is skipped when the bank holds only ``k``
  points, so ρ stays computable.
* ``per-place`` (needs the robot's pose): one memory slot per place. A new view of a place
  overwrites that place's earlier embedding (``same``), so revisits do not add votes and the bank
  approximates the lawn whatever the path; a place seen for the first time is stored like
  ``replace-oldest`` but up to ``capacity`` (the places bound the bank). A view without a place
  falls back to ``novelty`` within the patrol's size, so a pose outage cannot grow the bank.
* ``novelty`` (no pose): a view whose nearest bank point lies within the bank's "same look"
  distance overwrites that point instead of adding a vote — consecutive views of one patch, or a
  flower seen again and again, keep one slot; a novel view is stored like ``replace-oldest``.
* ``none``: the bank is frozen after patrol.
"""

from __future__ import annotations

from dataclasses import dataclass

from .rules import Action
from .settings import UpdatePolicy

__all__ = ["UpdatePlan", "plan_update"]


@dataclass(frozen=True, slots=True)
class UpdatePlan:
    """What to do to the bank after one decision.

    Attributes:
        store: Store the new embedding.
        overwrite: Slot the new embedding overwrites; None appends it (only when ``store``).
        delete: Slot to delete, or None.
    """

    store: bool = False
    overwrite: int | None = None
    delete: int | None = None


def plan_update(
    policy: UpdatePolicy,
    action: Action,
    *,
    size: int,
    limit: int,
    k: int,
    oldest: int | None,
    nearest: int | None,
    same: int | None = None,
) -> UpdatePlan:
    """Plan the bank update for one decision.

    Args:
        policy: The update policy.
        action: The decision just taken for the new embedding.
        size: Points in the bank now.
        limit: Most points the bank may hold under this policy (≤ capacity).
        k: Neighbours per density; the bank never shrinks below k.
        oldest: Slot of the oldest point (needed when ``size >= limit``).
        nearest: Slot of the new embedding's nearest neighbour (needed for a mow under
            ``mow-removes-nearest``).
        same: Under ``per-place`` / ``novelty``: the slot holding the earlier view of the same
            place (or the same look), which the new embedding overwrites; None: none.

    Returns:
        The plan.
    """
    if policy == "none":
        return UpdatePlan()
    if policy == "mow-removes-nearest" and action == "mow":
        if size <= k:
            return UpdatePlan()
        if nearest is None:
            msg = "mow-removes-nearest needs the nearest neighbour's slot for a mow"
            raise ValueError(msg)
        return UpdatePlan(delete=nearest)
    if policy in ("per-place", "novelty") and same is not None:
        return UpdatePlan(store=True, overwrite=same)
    if policy in ("replace-oldest", "mow-removes-nearest", "per-place", "novelty"):
        if size < limit:
            return UpdatePlan(store=True)
        if oldest is None:
            msg = "a full bank needs the oldest point's slot to overwrite"
            raise ValueError(msg)
        return UpdatePlan(store=True, overwrite=oldest)
    msg = f"unknown update policy {policy!r}"
    raise ValueError(msg)
