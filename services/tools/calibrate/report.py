"""What ``biomow calibrate`` prints: the ``[camera]`` block (a camera model file with ``--save``), and what it means.

Every line that is not the block is a TOML comment, so the whole output is itself a camera model
file, and can be appended to ``density.toml`` as it is and still loads.
"""

from __future__ import annotations

import numpy as np

from services.tools.calibrate.geometry import Calibration

__all__ = ["camera_block", "model_file", "report"]


def _num(x: float) -> str:
    """A float as TOML writes it, without trailing noise (0.39, not 0.39000000000000001)."""
    text = repr(float(x))
    return "0.0" if text == "-0.0" else text


def _pairs(points) -> str:
    return "[" + ", ".join(f"[{_num(a)}, {_num(b)}]" for a, b in points) + "]"


def camera_block(cal: Calibration) -> list[str]:
    """The ``[camera]`` table of this calibration: a camera model file's, or the density service's settings'."""
    m = cal.model
    size = [] if m.frame_size is None else [f"frame_size = [{m.frame_size[0]}, {m.frame_size[1]}]   # the photo's width, height: "
                                            "frames of another size are refused"]
    return [
        "[camera]",
        'type = "homography"',
        f"image_points = {_pairs(m.image_points)}   # u, v: 0…1 across and down the image",
        f"ground_points = {_pairs(m.ground_points)}   # forward, right: metres from the blade centre",
        *size,
    ]


def model_file(cal: Calibration, source: str) -> str:
    """The camera model file ``--save`` writes: the block under a comment saying what reads it."""
    return "\n".join([
        f"# biomow calibrate: {source}",
        "# The camera's model: the camera service reads it (model_file in its settings) and publishes it on",
        "# camera/model, where the density service takes it (docs/robot-guide.md, \"Calibrate the camera\").",
        *camera_block(cal),
    ]) + "\n"


def _cm(x: float) -> str:
    return f"{x * 100:.1f}"


def _row(cal: Calibration, row: int) -> str:
    size = cal.cell_size[row]
    across, along = size[..., 0], size[..., 1]
    spread = "" if np.ptp(across) < 0.0005 else f" ({_cm(across.min())}–{_cm(across.max())} across)"
    return f"{_cm(across.mean())} x {_cm(along.mean())} cm{spread}"


def report(cal: Calibration, source: str, picture: str, notes: list[str]) -> str:
    """All of stdout: a comment header, the block, the footprint and cell sizes as comments."""
    fp = cal.footprint
    gh, gw = cal.cell_size.shape[:2]
    lines = [
        f"# biomow calibrate: {source}",
        "# Save it with --save FILE and set model_file = FILE in the camera's settings (the camera publishes it",
        "# to every service); or paste it into the density's settings (overrides the camera's own; restart it).",
        *camera_block(cal),
        f"# view on the ground: {fp.near_m:.3f} to {fp.far_m:.3f} m ahead of the blade centre "
        f"(image centre {fp.centre_m:.3f} m), {fp.near_width_m:.3f} m wide at the near edge, "
        f"{fp.far_width_m:.3f} m at the far edge",
        f"# rarity cells ({gh} x {gw}), across x along the heading: far edge (row 0) {_row(cal, 0)}, "
        f"near edge (row {gh - 1}) {_row(cal, gh - 1)}",
        *(f"# note: {n}" for n in notes),
        f"# wrote {picture}: check that the ground grid's lines lie on the ground's own lines and marks",
    ]
    return "\n".join(lines)
