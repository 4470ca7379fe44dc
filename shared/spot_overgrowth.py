"""No grass trapped for ever: ground the rarity map has spared for weeks, with no flower on it now, is cut once.

The frame bank's overgrowth rule (:mod:`shared.density.places`) works per 0.5 m place and frame;
the spots spare much smaller ground — a plant and the grass the map's smoothing and the planner's
margin add around it — and that grass, spared every week, grows tall beside the plant (issue 33).
This rule works on that ground, per cell of the lawn frame (with a pose; without one no ground
cell can be told again from one view to the next, and nothing here applies):

* a cell's clock starts at its first spare since the disc last cut it;
* once it has run ``max_spared_days``, a spot on that cell is dropped (the disc cuts it) for
  ``pass_s`` — unless the spot looks like a flower now (``flower``: ``patrol-tail``, the spot's
  cell is nearer the patrol's rare tail than its grass, :meth:`PatchMemory.flower_like`; or
  ``ratio``, rarer than ``flower_ratio`` · τ, which cut most flowers in week 5 of a season);
* cutting the cell stops its clock.

Pure: numpy, no I/O, no clock (times in seconds, passed in). Off by default (``max_spared_days``
None): not yet judged on the season (docs/season.md, "No grass trapped for ever").
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

DAY_S = 86_400.0


#: due spots tallied against the truth (:meth:`SpotOvergrowth.tally`): on a plant in flower or not, kept as a flower or cut.
JUDGED = ("flower_kept", "flower_cut", "other_kept", "other_cut")


class SpotOvergrowthSettings(BaseModel):
    """The rule's settings; ``max_spared_days`` None switches it off.

    Attributes:
        max_spared_days: days a ground cell may stay spared before it is cut once.
        cell_m: side of a ground cell, metres (about a plant's size: the map's cells are 2-3 cm).
        pass_s: once due, the cell's spots are dropped this long (the rest of the pass).
        flower: how a due spot is told to be a flower (kept): ``patrol-tail`` (like the patrol's
            rarest patches rather than its grass), ``ratio`` (ρ < ``flower_ratio`` · τ).
        flower_ratio: with ``flower = "ratio"`` (or a memory without a rare tail): a spot whose
            cell is rarer than this share of τ looks like a flower; 0: nothing is kept.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    max_spared_days: float | None = Field(None, gt=0, allow_inf_nan=False)
    cell_m: float = Field(0.1, gt=0, le=2)
    pass_s: float = Field(3600.0, ge=0, allow_inf_nan=False)
    flower: Literal["patrol-tail", "ratio"] = "patrol-tail"
    flower_ratio: float = Field(0.5, ge=0, le=1)


class SpotOvergrowth:
    """Every ground cell the spots spared: since when, and until when a due cell is being cut."""

    def __init__(self, settings: SpotOvergrowthSettings) -> None:
        self.settings = settings
        self.since: dict[tuple[int, int], float] = {}  # first spare since the last cut, seconds
        self.forced_until: dict[tuple[int, int], float] = {}
        self.dropped = 0  # spots dropped by the rule (counted for the stats)
        self.last_due = np.zeros(0, bool)  # which spots of the last keep() were due (kept as flowers or dropped)
        self.judged = dict.fromkeys(JUDGED, 0)  # due spots by the check's word and the truth, where one is known (the season)

    @property
    def on(self) -> bool:
        return self.settings.max_spared_days is not None

    def keys(self, xy: np.ndarray) -> list[tuple[int, int]]:
        cells = np.floor(np.asarray(xy, np.float64).reshape(-1, 2) / self.settings.cell_m).astype(np.int64)
        return [(int(a), int(b)) for a, b in cells]

    def flowers(self, ratio: np.ndarray, like_tail: np.ndarray | None) -> np.ndarray:
        """(n,) bool: which spots look like a flower now, by ``flower`` — their cells' ρ/τ ``ratio`` (n,) and
        :meth:`PatchMemory.flower_like`'s ``like_tail`` (n,) (None: no rare tail kept, the ratio decides)."""
        if self.settings.flower == "patrol-tail" and like_tail is not None:
            return np.asarray(like_tail, bool).reshape(-1)
        return np.asarray(ratio, np.float64).reshape(-1) < self.settings.flower_ratio

    def keep(self, xy: np.ndarray, flower: np.ndarray, t: float) -> np.ndarray:
        """Which of the spots at ``xy`` (n, 2) lawn metres stay spared at ``t``; ``flower`` (n,) bool, each looks like one (:meth:`flowers`).

        Returns:
            (n,) bool; every spot when the rule is off.
        """
        n = len(np.asarray(xy).reshape(-1, 2))
        if not self.on or n == 0:
            self.last_due = np.zeros(n, bool)
            return np.ones(n, bool)
        s = self.settings
        assert s.max_spared_days is not None
        out, due = np.ones(n, bool), np.zeros(n, bool)
        for i, (key, bloom) in enumerate(zip(self.keys(xy), np.asarray(flower, bool).reshape(-1))):
            since = self.since.setdefault(key, t)
            until = self.forced_until.get(key)
            forced = until is not None and t <= until
            due[i] = forced or t - since > s.max_spared_days * DAY_S
            if bloom:  # a flower now: spared, its clock running
                continue
            if due[i]:
                if not forced:
                    self.forced_until[key] = t + s.pass_s
                out[i] = False
        self.last_due = due
        self.dropped += int((~out).sum())
        return out

    def tally(self, flower: np.ndarray, in_flower: np.ndarray) -> None:
        """The last :meth:`keep`'s due spots against the truth: ``flower`` its (n,) word, ``in_flower`` (n,) whether a plant
        in flower is on each (a simulator knows; the counts say how well the check tells, docs/season.md)."""
        due = self.last_due
        word, truth = np.asarray(flower, bool)[due], np.asarray(in_flower, bool)[due]
        for key, hit in zip(JUDGED, (truth & word, truth & ~word, ~truth & word, ~truth & ~word)):
            self.judged[key] += int(hit.sum())

    def cut(self, holds: Any) -> int:
        """Stop the clock of every cell the disc cut: ``holds`` maps (m, 2) cell centres to (m,) bool; how many."""
        keys = list(self.since)
        if not keys:
            return 0
        centres = (np.asarray(keys, np.float64) + 0.5) * self.settings.cell_m
        cut = np.asarray(holds(centres), bool)
        for key, was_cut in zip(keys, cut):
            if was_cut:
                self.since.pop(key, None)
                self.forced_until.pop(key, None)
        return int(cut.sum())

    def to_json(self) -> dict[str, Any]:
        return {"cell_m": self.settings.cell_m, "dropped": self.dropped, "judged": self.judged,
                "cells": [[k[0], k[1], v, self.forced_until.get(k)] for k, v in self.since.items()]}

    def load(self, data: dict[str, Any]) -> None:
        """A saved ledger; one of another cell size is not read (its cells are other ground)."""
        if data.get("cell_m") != self.settings.cell_m:
            return
        self.dropped = int(data.get("dropped", 0))
        self.judged |= {k: int(v) for k, v in data.get("judged", {}).items() if k in JUDGED}
        for ix, iy, since, until in data.get("cells", []):
            self.since[(int(ix), int(iy))] = float(since)
            if until is not None:
                self.forced_until[(int(ix), int(iy))] = float(until)
