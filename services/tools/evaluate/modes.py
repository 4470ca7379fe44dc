"""How ``biomow evaluate`` decides its frames: against the frozen patrol bank, or in sequence.

``frozen`` (the default) is the paper's real-lawn evaluation, which "processed each frame
independently" with the patrol's statistics: every frame is compared with the bank and τ exactly as
calibrated on the patrol, and no frame changes them, so the order of the frames does not matter.
``sequential`` is what the density service does on the robot: each frame is decided and then fed
to the bank's update policy (``density.update``) before the next one, so earlier frames shape the
later decisions (a patch seen many times comes to look common and is mown).

The rarity map (issue 21) follows the same modes: its patch memory is built from the patrol's
patches and calibrated once (:func:`patch_memory`); ``frozen`` judges every photo against it as it
is, ``sequential`` lets it learn each photo's grass cells after the photo is judged, as the density
service's rarity core does (:func:`judge_maps`).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from shared.density import BankDecision, MemoryBank, NotCalibrated, action_for
from shared.density.patches import PatchMemory, RarityVerdict
from shared.density.settings import PatchSettings

__all__ = ["MODES", "Mode", "decide_frames", "judge_maps", "patch_memory"]

Mode = Literal["frozen", "sequential"]
MODES: tuple[Mode, ...] = ("frozen", "sequential")


def decide_frames(bank: MemoryBank, vectors: np.ndarray, mode: Mode) -> list[BankDecision]:
    """Decide every frame's embedding in ``mode``.

    Args:
        bank: A calibrated patrol bank. ``frozen`` leaves it untouched; ``sequential`` updates it
            after every frame, as the density service's worker does (``MemoryBank.step``).
        vectors: (m, d) embeddings of the frames, in the order the robot would see them.
        mode: ``frozen`` or ``sequential``.

    Returns:
        m decisions (ρ, τ, action), in the order of ``vectors``.

    Raises:
        NotCalibrated: the bank has no τ yet.
        EmbeddingRejected: a vector of the wrong dimension or with NaN/inf.
    """
    tau = bank.tau
    if tau is None:
        msg = "the patrol bank is not calibrated: call calibrate() before deciding frames"
        raise NotCalibrated(msg)
    if mode == "sequential":
        return [bank.step(v) for v in vectors]
    if mode == "frozen":
        rho = bank.densities(vectors)  # one batched search; no update between frames
        return [BankDecision(float(r), tau, action_for(float(r), tau)) for r in rho]
    msg = f"mode must be one of {', '.join(MODES)}, got {mode!r}"
    raise ValueError(msg)


def patch_memory(patrol: np.ndarray, settings: PatchSettings | None = None) -> PatchMemory:
    """The patrol photos' patch memory, calibrated (its τ set by ``settings.tau``).

    Args:
        patrol: (n, gh, gw, c) patch features of the patrol photos, in name order.

    Raises:
        BankTooSmall: fewer than ``settings.min_patrol_views`` photos.
        EmbeddingRejected: patches with NaN/inf.
    """
    memory = PatchMemory(patrol.shape[1:3], patrol.shape[3], settings)
    for view in patrol:
        memory.add_patrol(view)
    memory.calibrate()
    return memory


def judge_maps(memory: PatchMemory, patches: np.ndarray, mode: Mode) -> list[RarityVerdict]:
    """Each photo's rarity map in ``mode``.

    Args:
        memory: A calibrated patch memory (:func:`patch_memory`). ``frozen`` leaves it untouched;
            ``sequential`` lets it learn each photo's common cells after judging it
            (``PatchMemory.learn``, as the density service does).
        patches: (m, gh, gw, c) patch features, in the order the robot would see them.

    Returns:
        m verdicts (ρ per cell, spared cells, τ, the map's action), in the order of ``patches``.
    """
    if mode not in MODES:
        msg = f"mode must be one of {', '.join(MODES)}, got {mode!r}"
        raise ValueError(msg)
    verdicts = []
    for view in patches:
        verdict = memory.judge(view)
        if mode == "sequential":
            memory.learn(view, verdict)
        verdicts.append(verdict)
    return verdicts
