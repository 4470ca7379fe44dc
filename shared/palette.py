"""The colours every biomow picture uses for the same things: mown is red, spared is green.

The live page (``services/tools/web/static/index.html``), the place map (``biomow map``, its
spared-share scale running red → green), the evaluate contact sheet and the demo's and season's
figures all draw a mow decision, a mown place or blades that cut in :data:`MOW`, and a spare
decision or a spared place in :data:`SPARE`; a test keeps the web page's values equal to these.
"""

from __future__ import annotations

MOW = "#c62828"  # red: a mow decision, blades on, a place mown
SPARE = "#1b7f3b"  # green: a spare decision, blades held off, a place spared
UNSEEN = "#c9c9c9"  # grey: no view there (the place map, the web page)
NEVER_MOWN = "#7a0019"  # dark red: seen and decided, never mown
BORDERLINE = "#555555"  # grey: frames whose density lies near τ
RARE = "#e000e0"  # magenta: a rare cell's tint over a photo (the contact sheet); no flower or leaf is this colour


def bgr(colour: str) -> tuple[int, int, int]:
    """``#rrggbb`` as OpenCV's (blue, green, red)."""
    r, g, b = (int(colour[i : i + 2], 16) for i in (1, 3, 5))
    return b, g, r


def rgba(colour: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """``#rrggbb`` as matplotlib's (r, g, b, a) in 0..1."""
    return tuple(int(colour[i : i + 2], 16) / 255 for i in (1, 3, 5)) + (alpha,)  # type: ignore[return-value]
