"""What every colonverify picture shares: readable text on any background and saying what it leaves out.

Pure helpers (no matplotlib import at module load): text on a colour-mapped cell is black or white by the
cell's luminance (``text_colour``), labels over images sit in a dark box (``LABEL_BOX``), and a figure
that shows part of what it could says so (``showing_note``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

LABEL_BOX = {"boxstyle": "round,pad=0.2", "facecolor": "black", "edgecolor": "none", "alpha": 0.75}
"""matplotlib ``bbox`` of a label drawn over an image: white text on it is readable on any picture."""

ACTION_ARROWS = {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}
"""Image-space direction (columns right, rows down) of each steering action; ``center`` has none."""

OUTLINE_COLOUR = "#ff2d95"
"""Edge of an outlined (constrained) cell: a magenta that viridis and grey images never contain."""


def relative_luminance(rgb: Sequence[float]) -> float:
    """WCAG relative luminance of an sRGB colour with channels in [0, 1] (0 black, 1 white)."""
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgb[:3]]
    return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]


def text_colour(rgb: Sequence[float]) -> str:
    """``"black"`` or ``"white"``, whichever contrasts more with a background of colour ``rgb`` (the WCAG
    contrast ratios against black and white are equal at luminance 0.179)."""
    return "black" if relative_luminance(rgb) > 0.179 else "white"


def text_colour_on(cmap: str, value: float, vmin: float = 0.0, vmax: float = 1.0) -> str:
    """``text_colour`` of the cell colour that colour map ``cmap`` gives ``value`` on ``[vmin, vmax]``."""
    import matplotlib

    t = 0.0 if vmax <= vmin else (float(value) - vmin) / (vmax - vmin)
    return text_colour(matplotlib.colormaps[cmap](min(max(t, 0.0), 1.0)))


def constrained_cells(lo: npt.ArrayLike, hi: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Which inputs of a box ``[lo, hi]`` a property constrains differently from the most common interval
    (for ``theta_down``: the bright bottom row); none when all intervals are equal."""
    pairs = list(zip(np.asarray(lo, dtype=float).ravel(), np.asarray(hi, dtype=float).ravel(), strict=True))
    if not pairs:
        return np.zeros(0, dtype=bool)
    default = Counter(pairs).most_common(1)[0][0]
    return np.array([p != default for p in pairs], dtype=bool)


def showing_note(shown: int, total: int, what: str, which: str, where: str) -> str:
    """``showing 8 of 30 counterexamples (the 8 with the largest margin; all are in results.json)`` or,
    when nothing is left out, ``all 3 counterexamples``."""
    if shown >= total:
        return f"all {total} {what}"
    return f"showing {shown} of {total} {what} ({which}; all are in {where})"
