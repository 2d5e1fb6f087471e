"""The non-finite guard, in the spirit of `optax.apply_if_finite`: an update is taken only when everything it
produced is finite, else the old values are kept and the skip counted; after `max_skips` skips in a row the
caller restores its last good parameters (docs/design.md § The agent step)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp


def all_finite(tree) -> jax.Array:
    """Whether every entry of every leaf is finite: one reduction over the leaves laid end to end. (One
    reduction per leaf is one or two kernels per leaf, ≈ 65 of the LRU step's ≈ 320; a reduction over the
    concatenated per-leaf flags is split back into those by XLA, so the values are concatenated.)"""
    return jnp.all(jnp.isfinite(jnp.concatenate([jnp.ravel(leaf) for leaf in jax.tree.leaves(tree)])))


class GuardState(NamedTuple):
    skips_in_row: jax.Array  # int32
    skips_total: jax.Array  # int32
    restores: jax.Array  # int32

    @classmethod
    def init(cls) -> GuardState:
        zero = jnp.asarray(0, jnp.int32)
        return cls(zero, zero, zero)


@dataclass(frozen=True)
class FiniteGuard:
    max_skips: int

    def __post_init__(self):
        if self.max_skips < 1:
            raise ValueError(f"max_skips must be ≥ 1, got {self.max_skips}")

    def apply(self, ok: jax.Array, proposed, current, state: GuardState):
        """(`proposed` if ok else `current`, leafwise; whether this skip is the `max_skips`-th in a row, when
        the caller restores; the new counts, the run of skips restarting after a restore)."""
        skips_in_row = jnp.where(ok, 0, state.skips_in_row + 1)
        restore = skips_in_row >= self.max_skips
        kept = jax.tree.map(lambda new, old: jnp.where(ok, new, old), proposed, current)
        counts = GuardState(jnp.where(restore, 0, skips_in_row), state.skips_total + (~ok).astype(jnp.int32),
                            state.restores + restore.astype(jnp.int32))
        return kept, restore, counts
