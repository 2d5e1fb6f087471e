"""Random-direction controls for a fine-tuning result.

A fine-tuned actor θ_ft = θ_pre + Δ is compared against actors moved from θ_pre by the same distance in random
directions, leaf by leaf: θ_pre + ‖Δ_l‖₂ · r_l/‖r_l‖₂ with r_l ~ N(0, I) for every weight array l. If the
evaluation of those controls stays at the clone's level, the evaluation is smooth at that distance and what
the fine-tuned actor gains or loses is the update's direction, not the size of the change.
"""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np


def random_directions(before, after, count: int, seed: int = 0) -> list:
    """`count` copies of `before` (an Equinox module) moved by `after`'s per-leaf distance from it in random
    directions (same structure, float leaves only; integer and static leaves stay `before`'s)."""
    base, static = eqx.partition(before, eqx.is_inexact_array)
    moved, _ = eqx.partition(after, eqx.is_inexact_array)
    rng = np.random.default_rng(seed)

    def direction(x, y):
        x, y = np.asarray(x), np.asarray(y)
        r = rng.standard_normal(x.shape).astype(x.dtype)
        return x + r * (np.linalg.norm(y - x) / max(float(np.linalg.norm(r)), 1e-30))

    return [eqx.combine(jax.tree.map(direction, base, moved), static) for _ in range(count)]


def distance(before, after) -> float:
    """‖θ_after − θ_before‖₂ over the float leaves."""
    a, b = (jax.tree.leaves(eqx.filter(m, eqx.is_inexact_array)) for m in (before, after))
    return float(np.sqrt(sum(np.sum((np.asarray(y) - np.asarray(x)) ** 2) for x, y in zip(a, b, strict=True))))
