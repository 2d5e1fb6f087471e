"""One flat real buffer for a PyTree, so a jitted per-step function takes and returns a single array.

Dispatching a jitted call costs about 10 µs per argument leaf on CPU; packing the whole agent state
(parameters, states, traces) into one float buffer makes that a single leaf, and lets the buffer be
donated. Complex leaves are stored as their real and imaginary parts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

PyTree = Any


@dataclass(frozen=True)
class _Leaf:
    shape: tuple[int, ...]
    dtype: np.dtype
    offset: int

    @property
    def complex(self) -> bool:
        return jnp.issubdtype(self.dtype, jnp.complexfloating)

    @property
    def size(self) -> int:
        return math.prod(self.shape) * (2 if self.complex else 1)


@dataclass(frozen=True)
class Flattener:
    """Maps a PyTree of a fixed structure to a 1-D real buffer (`pack`) and back (`unpack`).

    Hashable, so it can be closed over or passed as a static argument to `jax.jit`.
    """

    treedef: Any
    leaves: tuple[_Leaf, ...]
    dtype: np.dtype
    size: int

    @classmethod
    def of(cls, tree: PyTree) -> "Flattener":
        arrays, treedef = jax.tree.flatten(tree)
        real = [jnp.real(jnp.zeros((), a.dtype)).dtype for a in arrays]
        dtype = jnp.result_type(*real) if real else jnp.float32
        leaves, offset = [], 0
        for a in arrays:
            leaf = _Leaf(tuple(a.shape), np.dtype(a.dtype), offset)
            leaves.append(leaf)
            offset += leaf.size
        return cls(treedef, tuple(leaves), np.dtype(dtype), offset)

    def pack(self, tree: PyTree) -> jax.Array:
        parts = []
        for leaf, a in zip(self.leaves, jax.tree.leaves(tree), strict=True):
            a = jnp.asarray(a)
            if leaf.complex:
                parts += [jnp.real(a).ravel(), jnp.imag(a).ravel()]
            else:
                parts.append(a.ravel())
        return jnp.concatenate([p.astype(self.dtype) for p in parts]) if parts else jnp.zeros(0, self.dtype)

    def unpack(self, buffer: jax.Array) -> PyTree:
        arrays = []
        for leaf in self.leaves:
            n = math.prod(leaf.shape)
            if leaf.complex:
                re = buffer[leaf.offset : leaf.offset + n]
                im = buffer[leaf.offset + n : leaf.offset + 2 * n]
                arrays.append((re + 1j * im).astype(leaf.dtype).reshape(leaf.shape))
            else:
                arrays.append(buffer[leaf.offset : leaf.offset + n].astype(leaf.dtype).reshape(leaf.shape))
        return jax.tree.unflatten(self.treedef, arrays)
