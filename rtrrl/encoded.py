"""A frame encoder in front of a recurrent network, learned with it online (docs/design.md § The agent step).

    x_t = enc_φ(o_t),   (s_t, z_t) = net_θ(s_{t−1}, x_t)

`EncodedNet` has `RecurrentNet`'s interface, with frames for inputs, so the agent fine-tunes the encoder with the
rest (params `finetune.encoder: tuned`). Its online gradient of a scalar f(z_t), for ∂f/∂z_t = dz:

* θ (cell and readout) through the cell's traces, exactly as `RecurrentNet.grads` at the latent x_t;
* φ through the current input only: ∂f/∂φ ≈ (∂f/∂x_t |_{s_{t−1}}) · ∂x_t/∂φ — **truncated to the current step**
  through the recurrence (the earlier inputs x_{<t} held fixed). Its state keeps s_{t−1} for ∂s_t/∂x_t; the
  gradient at x_t is a vector-Jacobian product of the cell's one step and the readout (for an approximate cell,
  RFLO, through its feedback matrix B instead of Wᵀ, as for θ), then of the encoder at o_t.

Exact RTRL through the encoder would carry ∂s_t/∂φ, an (H × |φ|) trace (64 × 128 k ≈ 8 M numbers for CarRacing's
encoder), updated with the full Jacobian ∂x_t/∂φ (one backward pass of the CNN per latent dimension) at every
step: docs/notebook.md measures why that is not affordable here.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from rtrrl.cells.base import where_reset
from rtrrl.networks import RecurrentNet

PyTree = Any


class EncodedNet(eqx.Module):
    """enc_φ then net_θ; state (s_t, s_{t−1}), traces the cell's; inputs are frames (what the encoder takes)."""

    encoder: eqx.Module
    net: RecurrentNet
    frame_shape: tuple[int, ...] = eqx.field(static=True)

    @property
    def cell(self):
        return self.net.cell

    @property
    def out_size(self) -> int:
        return self.net.out_size

    @property
    def input_shape(self) -> tuple[int, ...]:
        return self.frame_shape

    def init_state(self) -> PyTree:
        s0 = self.net.cell.init_state()
        return s0, s0

    def init_traces(self) -> PyTree:
        return self.net.cell.init_traces()

    def project(self) -> EncodedNet:
        return eqx.tree_at(lambda n: n.net, self, self.net.project())

    def feedback_matrix(self, key: jax.Array) -> jax.Array | None:
        return self.net.feedback_matrix(key)

    def _previous(self, state, reset):
        return where_reset(reset, self.net.cell.init_state(), state[0])

    def step(self, state, frame, reset=False):
        """Plain step: ((s_t, s_{t−1}), z_t)."""
        previous = self._previous(state, reset)
        s, z = self.net.step(previous, self.encoder(frame), False)
        return (s, previous), z

    def step_traced(self, state, traces, frame, reset=False):
        """Step with the trace update: ((s_t, s_{t−1}), traces_t, z_t)."""
        previous = self._previous(state, reset)
        traces = where_reset(reset, self.net.cell.init_traces(), traces)
        s, traces, z = self.net.step_traced(previous, traces, self.encoder(frame), False)
        return (s, previous), traces, z

    def grads(self, state, traces, frame, dz: jax.Array, feedback: jax.Array | None,
              through_input: bool = True) -> EncodedNet:
        """∂f/∂(φ, θ) for dz = ∂f/∂z_t at the state and traces of time t (see the module docstring); without
        `through_input`, θ's alone (φ's zero: f's dependence on x_t is not followed)."""
        s, previous = state
        x, pull_encoder = jax.vjp(lambda enc: enc(frame), self.encoder)
        d_net = self.net.grads(s, traces, x, dz, feedback)
        if not through_input:
            return EncodedNet(jax.tree.map(jnp.zeros_like, self.encoder), d_net, self.frame_shape)
        cell = self.net.cell
        y, pull_output = jax.vjp(lambda x: cell.output(cell.advance(previous, x), x), x)
        dy = feedback @ dz if feedback is not None else jax.vjp(lambda y: self.net.readout(y), y)[1](dz)[0]
        (dx,) = pull_output(dy)
        # the barrier keeps XLA from fusing the cell's (for the LRU complex) gradient into the CNN's backward pass,
        # which made the LRU's step 2.8× slower (2.3 ms against 0.84 for this call, 96×96 frames, one core)
        (d_encoder,) = pull_encoder(jax.lax.optimization_barrier(dx))
        return EncodedNet(d_encoder, d_net, self.frame_shape)


def encoded(encoder: eqx.Module, net: RecurrentNet, frame_shape) -> EncodedNet:
    return EncodedNet(encoder, net, tuple(frame_shape))
