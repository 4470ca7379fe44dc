"""How ``biomow evaluate`` decides its frames: against the frozen patrol bank, or in sequence.

``frozen`` (the default) is the paper's real-lawn evaluation, which "processed each frame
independently" with the patrol's statistics: every frame is compared with the bank and τ exactly as
calibrated on the patrol, and no frame changes them, so the order of the frames does not matter.
``sequential`` is what the density service does on the robot: each frame is decided and then fed
to the bank's update policy (``density.update``) before the next one, so earlier frames shape the
later decisions (a patch seen many times comes to look common and is mown).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from shared.density import BankDecision, MemoryBank, NotCalibrated, action_for

__all__ = ["MODES", "Mode", "decide_frames"]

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
