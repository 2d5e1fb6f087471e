"""Before/after comparisons of the same evaluation episodes (the same clone on the same tracks)."""

from __future__ import annotations

import numpy as np


def paired_change(before: list[float], after: list[float]) -> tuple[float, int]:
    """(median over episodes of after − before, episodes that rose) for returns of the same episodes in the same
    order. Unlike the change of the medians, it does not depend on which episodes swap places in the ranking."""
    deltas = np.asarray(after, float) - np.asarray(before, float)
    if len(before) != len(after) or deltas.size == 0:
        raise ValueError("paired_change needs the same, non-empty episodes before and after: "
                         f"{len(before)} vs {len(after)}")
    return float(np.median(deltas)), int(np.sum(deltas > 0))
