"""The density core's rarity map: a patch memory beside the frame bank, patrolled, calibrated and kept with it.

The frame bank (``shared.density.core``) stays what it was — σ_D, the places, the frame's own
density — and this decides where the blade may run: each view's patches are judged against the
memory (``shared.density.patches``), and the frame's published decision is the map's. The memory
has its own snapshot and journal (``shared.density.patch_store``), in ``state_dir/patches``, so
the bank's journal replays exactly as before and the memory replays what it took.

It follows the same stages: patrol views fill it, the end of the patrol calibrates it (with the
bank), a new session (a frame more than ``session_gap_s`` after the last) sets τ again on the
memory as it is now, an operator's spare share sets τ at once, a reset starts it over.

What it spared is counted twice: since the memory began, and in this session (from the
session's first view, or from the last change of the aim), the share the gardener's spare share
is held to (:attr:`RarityCore.session_share`).
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from shared.details import RarityStats

from .errors import BankTooSmall
from .patch_store import PatchStore
from .patches import PatchMemory, RarityVerdict
from .rules import tau_from_rule
from .settings import CappedDeviationRule, GrassDeviationRule, PatchSettings, SpareShareRule

log = logging.getLogger("biomow.density")


class RarityCore:
    """One lawn's patch memory and its store; the density core calls it under its own lock."""

    def __init__(self, settings: PatchSettings, store: PatchStore, session_gap_s: float, each_session: bool) -> None:
        self.settings = settings
        self.store = store
        self.memory: PatchMemory | None = None
        self.session_gap_s, self.each_session = session_gap_s, each_session
        self.last_t: float | None = None
        self.tau_share: float | None = None
        self.counts = {"judged": 0, "spared": 0, "spared_cells": 0, "cells": 0}
        self.session = {"spared_cells": 0, "cells": 0}  # this session's ground, since its start or the aim's change
        self.recent: deque[np.ndarray] = deque(maxlen=max(settings.share_window, 1))  # (cells,) maps the share's τ follows
        self._window: np.ndarray | None = None  # self.recent joined, made when first needed after a change
        self.floor: float | None = None  # capped-deviation's floor, the grass-deviation τ of the session's calibration

    @property
    def calibrated(self) -> bool:
        return self.memory is not None and self.memory.tau is not None

    def restore(self) -> list[str]:
        found = self.store.restore(self.settings)
        self.memory = found.memory
        if self.memory is not None:
            meta = found.metadata
            self.last_t = meta.get("last_t")
            self.tau_share = meta.get("tau_share")
            self.counts.update({k: int(v) for k, v in meta.get("counts", {}).items() if k in self.counts})
            self.session.update({k: int(v) for k, v in meta.get("session", {}).items() if k in self.session})
            self.store.snapshot(self.memory, self._metadata())  # the journal replayed is folded in
            log.info("resumed patch memory: %d patches, %d patrol views, τ=%s", self.memory.size, self.memory.patrol_views, self.memory.tau)
        return found.problems

    def patrol(self, patches: np.ndarray) -> None:
        """One patrol view's (gh, gw, c) patches, journalled first."""
        memory = self._memory_for(patches)
        p = memory.check(patches)
        self.store.patrol_view(p.reshape(memory.cells, memory.dim), memory.views)
        memory.add_patrol(p)

    def start_mowing(self) -> float:
        """End of the patrol: the memory and τ (snapshotted). Raises BankTooSmall without enough views."""
        if self.memory is None:
            raise BankTooSmall("no patrol view carried patches; the embedder must publish them (patches = true)")
        tau = self.memory.calibrate(self._rule())
        self._set_floor()
        self.store.snapshot(self.memory, self._metadata())
        log.info("patch memory calibrated: %d patches, τ=%.4g", self.memory.size, tau)
        return tau

    def judge(self, patches: np.ndarray, t: float | None, cut: np.ndarray | None = None) -> RarityVerdict:
        """The view's rarity map; the memory then learns the view's grass (journalled); ``cut``: cells on cut ground."""
        assert self.memory is not None
        if t is not None and self.last_t is not None and t - self.last_t > self.session_gap_s:
            self.session = dict.fromkeys(self.session, 0)
            self.recent.clear()  # last session's ground has grown since
            self._window = None
            if self.each_session:
                old = self.memory.tau
                self.memory.recalibrate(self._rule())
                self._set_floor()
                self.store.snapshot(self.memory, self._metadata() | {"last_t": t})
                log.info("new session: patch τ recalibrated %.4g → %.4g", old or float("nan"), self.memory.tau)
        if t is not None:
            self.last_t = t
        verdict = self.memory.judge(patches)
        self._follow_the_share(verdict)
        slots, cells = self.memory.learn(patches, verdict, cut, self._ground_centre())
        if len(slots):
            self.store.learned(slots, np.asarray(patches, np.float32).reshape(self.memory.cells, self.memory.dim)[cells])
        c = self.counts
        c["judged"] += 1
        c["spared"] += verdict.action == "spare"
        for tally in (c, self.session):
            tally["spared_cells"] += int(verdict.spared.sum())
            tally["cells"] += verdict.spared.size
        return verdict

    def set_spare_share(self, share: float) -> float | None:
        self.tau_share = share
        self.session = dict.fromkeys(self.session, 0)  # held to the new aim from here
        tau = None
        if self.calibrated:
            assert self.memory is not None
            tau = self.memory.recalibrate(SpareShareRule(share=share))
            if len(self.recent) == self.settings.share_window > 0:  # the ground being mown is known: its quantile at once
                tau = self.memory.tau = tau_from_rule(SpareShareRule(share=share), self._window_cells())
        if self.memory is not None:
            self.store.snapshot(self.memory, self._metadata())
        return tau

    def snapshot(self) -> None:
        if self.memory is not None:
            self.store.snapshot(self.memory, self._metadata())

    def reset(self) -> None:
        self.store.discard()
        self.memory, self.last_t, self.tau_share = None, None, None
        self.recent.clear()
        self._window = None
        self.floor = None
        self.counts = dict.fromkeys(self.counts, 0)
        self.session = dict.fromkeys(self.session, 0)

    def close(self) -> None:
        self.store.close()

    def stats(self) -> RarityStats:
        """The map's figures for ``density/stats``."""
        m, c = self.memory, self.counts
        rule = self._rule() or self.settings.tau
        return RarityStats(tau=m.tau if m is not None else None, tau_rule=rule.rule, memory=m.size if m is not None else 0,
                           judged=c["judged"], spotted=c["spared"], spared_cell_share=self.spared_cell_share,
                           session_share=self.session_share, session_cells=self.session["cells"],
                           aim_share=rule.share if isinstance(rule, SpareShareRule) else None)

    @property
    def spared_cell_share(self) -> float | None:
        """Share of the judged ground (cells) spared so far."""
        return _share(self.counts)

    @property
    def session_share(self) -> float | None:
        """Share of the ground judged this session (since its first view or the aim's last change) that was spared."""
        return _share(self.session)

    def _memory_for(self, patches: np.ndarray) -> PatchMemory:
        if self.memory is None:
            shape = np.shape(patches)
            if len(shape) != 3:
                from .errors import EmbeddingRejected

                raise EmbeddingRejected(f"patches must be (rows, cols, channels), got shape {shape}", "dim")
            self.memory = PatchMemory((shape[0], shape[1]), shape[2], self.settings)
            self.store.snapshot(self.memory, self._metadata())
        return self.memory

    def _rule(self) -> SpareShareRule | None:
        return SpareShareRule(share=self.tau_share) if self.tau_share is not None else None

    def _set_floor(self) -> None:
        """capped-deviation's floor, set where τ is: the grass-deviation τ at its z on the calibration views."""
        rule = self._rule() or self.settings.tau
        assert self.memory is not None
        self.floor = self.memory.tau_for(GrassDeviationRule(z=rule.z)) if isinstance(rule, CappedDeviationRule) else None

    def _follow_the_share(self, verdict: RarityVerdict) -> None:
        """With τ by a spare share, τ becomes that share's quantile of the last ``share_window`` views' cells (issue 33 item 5).

        The share is of the ground being mown, so it is read there, not on the patrol: a lawn looks
        rarer once cut, and a τ set on the patrol spared a third more than the aim in a first session.
        The view just judged was decided with the τ before it.
        """
        if self.settings.share_window == 0:
            return
        self.recent.append(verdict.density.ravel())  # the learning gate's ground too (:meth:`_ground_centre`)
        self._window = None
        rule = self._rule() or self.settings.tau
        if not isinstance(rule, (SpareShareRule, CappedDeviationRule)) or len(self.recent) < self.settings.share_window:
            return
        assert self.memory is not None
        tau = tau_from_rule(SpareShareRule(share=rule.share), self._window_cells())
        if isinstance(rule, CappedDeviationRule):
            if self.floor is None:  # after a restart: the floor is not kept, read it again
                self._set_floor()
            assert self.floor is not None
            tau = min(self.floor, tau)
        self.memory.tau = tau

    def _ground_centre(self) -> float | None:
        """The median log ρ of the last ``share_window`` views' cells, once that many were judged: where the
        learning gate reads the grass, so it follows the lawn's look as it is mown (docs/spots.md)."""
        if self.settings.update.gate != "grass" or len(self.recent) < self.settings.share_window or not self.recent:
            return None
        return float(np.median(np.log(np.maximum(self._window_cells(), np.finfo(np.float64).tiny))))

    def _window_cells(self) -> np.ndarray:
        """The last ``share_window`` views' cells in one array, joined once per view for the share's τ and the gate."""
        if self._window is None:
            self._window = np.concatenate(self.recent)
        return self._window

    def _metadata(self) -> dict:
        return {"last_t": self.last_t, "tau_share": self.tau_share, "counts": dict(self.counts), "session": dict(self.session)}


def _share(counts: dict[str, int]) -> float | None:
    return counts["spared_cells"] / counts["cells"] if counts["cells"] else None
