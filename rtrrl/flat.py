"""Two flat buffers for a PyTree, so a jitted per-step function takes and returns a couple of arrays.

Dispatching a jitted call costs microseconds per argument leaf on CPU; packing the whole agent state
(parameters, states, traces, optimizer moments) into one float buffer plus one uint32 buffer (PRNG keys,
counters, flags) makes that two leaves. Complex leaves are stored as their
real and imaginary parts; 32-bit integers are bit-cast, booleans stored as 0/1.

Inside a jitted step, XLA writes each packed leaf with a loop over the leaf's flattened elements and inlines
into it the cheap elementwise operations that compute the leaf (to XLA's CPU fusion, real cos and sin are
cheap). A per-row factor such a chain broadcasts is then evaluated once per element, not once per row: the
LRU's λ, hence `rtrrl.cells.lru._computed_once`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

PyTree = Any


class Buffers(NamedTuple):
    real: jax.Array  # float, 1-D
    bits: jax.Array  # uint32, 1-D


@dataclass(frozen=True)
class _Leaf:
    shape: tuple[int, ...]
    dtype: np.dtype
    offset: int

    @property
    def kind(self) -> str:
        if np.issubdtype(self.dtype, np.complexfloating):
            return "complex"
        if np.issubdtype(self.dtype, np.floating):
            return "real"
        if self.dtype == np.bool_ or (np.issubdtype(self.dtype, np.integer) and self.dtype.itemsize == 4):
            return "bits"
        raise TypeError(f"cannot pack leaves of dtype {self.dtype}")

    @property
    def count(self) -> int:
        return math.prod(self.shape)

    @property
    def size(self) -> int:
        return self.count * (2 if self.kind == "complex" else 1)


@dataclass(frozen=True)
class Flattener:
    """Maps a PyTree of a fixed structure to `Buffers` (`pack`) and back (`unpack`). Hashable."""

    treedef: Any
    leaves: tuple[_Leaf, ...]
    dtype: np.dtype
    sizes: tuple[int, int]

    @classmethod
    def of(cls, tree: PyTree) -> Flattener:
        arrays, treedef = jax.tree.flatten(tree)
        reals = [np.real(np.zeros((), a.dtype)).dtype for a in arrays if jnp.issubdtype(a.dtype, jnp.inexact)]
        dtype = np.dtype(jnp.result_type(*reals)) if reals else np.dtype(np.float32)
        leaves, offsets = [], {"real": 0, "bits": 0}
        for a in arrays:
            probe = _Leaf(tuple(a.shape), np.dtype(a.dtype), 0)
            buffer = "bits" if probe.kind == "bits" else "real"
            leaves.append(_Leaf(probe.shape, probe.dtype, offsets[buffer]))
            offsets[buffer] += probe.size
        return cls(treedef, tuple(leaves), dtype, (offsets["real"], offsets["bits"]))

    def pack(self, tree: PyTree) -> Buffers:
        real, bits = [], []
        for leaf, a in zip(self.leaves, jax.tree.leaves(tree), strict=True):
            a = jnp.asarray(a).ravel()
            if leaf.kind == "complex":
                real += [jnp.real(a).astype(self.dtype), jnp.imag(a).astype(self.dtype)]
            elif leaf.kind == "real":
                real.append(a.astype(self.dtype))
            elif leaf.dtype == np.bool_:
                bits.append(a.astype(jnp.uint32))
            else:
                bits.append(jax.lax.bitcast_convert_type(a, jnp.uint32))
        cat = lambda parts, dtype: jnp.concatenate(parts) if parts else jnp.zeros(0, dtype)
        return Buffers(cat(real, self.dtype), cat(bits, jnp.uint32))

    def unpack(self, buffers: Buffers) -> PyTree:
        arrays = []
        for leaf in self.leaves:
            n, o = leaf.count, leaf.offset
            if leaf.kind == "complex":
                part = buffers.real[o : o + n] + 1j * buffers.real[o + n : o + 2 * n]
            elif leaf.kind == "real":
                part = buffers.real[o : o + n]
            elif leaf.dtype == np.bool_:
                part = buffers.bits[o : o + n] != 0
            else:
                part = jax.lax.bitcast_convert_type(buffers.bits[o : o + n], leaf.dtype)
            arrays.append(part.astype(leaf.dtype).reshape(leaf.shape))
        return jax.tree.unflatten(self.treedef, arrays)

