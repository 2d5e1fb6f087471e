"""A recurrent network = one online cell + a linear readout, and its online gradient.

    y_t = cell.output(s_t, x_t) ∈ R^H,    z_t = W y_t + b ∈ R^K

For a scalar f(z_t) the gradient reaches the cell as dy = Wᵀ ∂f/∂z, or, for a cell whose rule is
approximate (RFLO), through a fixed random feedback matrix instead: dy = B ∂f/∂z with B ∈ R^{H×K}
(feedback alignment, so no weight transport).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from rtrrl.cells import OnlineCell, make_cell


class RecurrentNet(eqx.Module):
    cell: OnlineCell
    readout: eqx.nn.Linear

    def __init__(self, cell: OnlineCell, out_size: int, *, key: jax.Array, readout_scale: float = 1.0):
        self.cell = cell
        dtype = jax.tree.leaves(cell)[0].dtype
        readout = eqx.nn.Linear(cell.output_size, out_size, key=key, dtype=dtype)
        self.readout = eqx.tree_at(lambda r: r.weight, readout, readout.weight * readout_scale)

    @classmethod
    def build(cls, kind: str, input_size: int, hidden_size: int, out_size: int, *, key, readout_scale=1.0, **options):
        k_cell, k_out = jax.random.split(key)
        cell = make_cell(kind, input_size, hidden_size, key=k_cell, **options)
        return cls(cell, out_size, key=k_out, readout_scale=readout_scale)

    @property
    def out_size(self) -> int:
        return self.readout.out_features

    @property
    def input_shape(self) -> tuple[int, ...]:
        return (self.cell.input_size,)

    def init_state(self):
        return self.cell.init_state()

    def init_traces(self):
        return self.cell.init_traces()

    def project(self) -> RecurrentNet:
        """Parameters back into their valid set (e.g. the CT-RNN's τ ≥ 1) after an update."""
        return eqx.tree_at(lambda n: n.cell, self, self.cell.project())

    def feedback_matrix(self, key: jax.Array) -> jax.Array | None:
        """Fixed random B (H×K) for approximate cells, else None (the exact Wᵀ is used)."""
        if self.cell.exact:
            return None
        H, K = self.cell.output_size, self.out_size
        return jax.random.normal(key, (H, K), self.readout.weight.dtype) / jnp.sqrt(H)

    def step(self, state, x, reset=False):
        """Plain step: (s_t, z_t)."""
        state, y = self.cell.step(state, x, reset)
        return state, self.readout(y)

    def step_traced(self, state, traces, x, reset=False):
        """Step with the trace update: (s_t, traces_t, z_t)."""
        state, traces, y = self.cell.step_traced(state, traces, x, reset)
        return state, traces, self.readout(y)

    def grads(self, state, traces, x, dz: jax.Array, feedback: jax.Array | None,
              through_input: bool = True) -> RecurrentNet:
        """∂f/∂θ for dz = ∂f/∂z_t, at the state and traces of time t (`through_input`: `EncodedNet`'s; the input
        of a plain network is data)."""
        y = self.cell.output(state, x)
        d_readout, dy = jax.vjp(lambda r, y: r(y), self.readout, y)[1](dz)
        if feedback is not None:
            dy = feedback @ dz
        return eqx.tree_at(lambda n: (n.cell, n.readout), self, (self.cell.grads(state, traces, x, dy), d_readout))
