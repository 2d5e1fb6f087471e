"""Random-direction controls for a fine-tuning result, and the agreement of several fine-tuning runs.

A fine-tuned actor θ_ft = θ_pre + Δ is compared against actors moved from θ_pre by the same distance in random
directions, leaf by leaf: θ_pre + ‖Δ_l‖₂ · r_l/‖r_l‖₂ with r_l ~ N(0, I) for every weight array l. If the
evaluation of those controls stays at the clone's level, the evaluation is smooth at that distance and what
the fine-tuned actor gains or loses is the update's direction, not the size of the change.

Several runs of one recipe from one clone (noise draws) give changes Δ_d = θ_d − θ_pre. Their pairwise cosines
say whether the draws move the weights the same way, and θ_pre + mean_d Δ_d (optionally rescaled to the draws'
mean norm) is the clone moved by what the draws share.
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
    return float(np.linalg.norm(flat_change(before, after)))


def flat_change(before, after) -> np.ndarray:
    """θ_after − θ_before over the float leaves, as one vector (float64, in `jax.tree.leaves` order)."""
    a, b = (jax.tree.leaves(eqx.filter(m, eqx.is_inexact_array)) for m in (before, after))
    return np.concatenate([np.ravel(np.asarray(y, np.float64) - np.asarray(x, np.float64))
                           for x, y in zip(a, b, strict=True)])


def moved_by(before, change: np.ndarray):
    """`before` with the flat vector `change` (`flat_change`'s layout) added to its float leaves."""
    base, static = eqx.partition(before, eqx.is_inexact_array)
    leaves, treedef = jax.tree.flatten(base)
    sizes = np.cumsum([0] + [x.size for x in leaves])
    if sizes[-1] != change.size:
        raise ValueError(f"a change of {change.size} numbers for a model of {sizes[-1]}")
    new = [np.asarray(x) + change[i:j].reshape(x.shape).astype(x.dtype)
           for x, i, j in zip(leaves, sizes[:-1], sizes[1:])]
    return eqx.combine(jax.tree.unflatten(treedef, new), static)


def cosine(u: np.ndarray, v: np.ndarray) -> float:
    """u·v / (‖u‖ ‖v‖); 0 where either is 0."""
    norms = float(np.linalg.norm(u) * np.linalg.norm(v))
    return float(u @ v) / norms if norms > 0 else 0.0
