"""The interface every recurrent cell implements, and the parts all cells share.

A cell is an Equinox module whose array fields are its trainable parameters θ. It maps the previous
state s_{t-1} and the input x_t ∈ R^I to s_t, and exposes a real output y_t = output(s_t, x_t) ∈ R^O.

Online gradients. Alongside the state, a cell carries *traces*: a PyTree holding (an approximation of)
the sensitivities ∂s_t/∂θ. **Layout, everywhere: the hidden-unit axis comes first**, i.e. a trace leaf
has shape (H, ...) and entry [k, ...] is the sensitivity of hidden unit k. Given the error
dL_t/dy_t, `grads` returns dL_t/dθ with the same structure as the cell, combining

    dL_t/dθ = ∂y_t/∂θ|_direct · dy  +  (∂y_t/∂s_t · dy) · ∂s_t/∂θ   (the second factor from the traces).

Episode boundaries: `reset=True` at step t means x_t is the first input of a new episode, so the
state and the traces are set to their initial values before the step.
"""

from __future__ import annotations

import abc
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

PyTree = Any


def where_reset(reset: jax.Array | bool, initial: PyTree, current: PyTree) -> PyTree:
    """Leafwise `initial if reset else current` (jit-friendly)."""
    return jax.tree.map(lambda a, b: jnp.where(reset, a, b), initial, current)


def zeros_like_cell(cell: eqx.Module) -> eqx.Module:
    """A gradient PyTree shaped like `cell` with every parameter zero."""
    return jax.tree.map(jnp.zeros_like, cell)


class OnlineCell(eqx.Module):
    """Abstract recurrent cell with an online (forward-mode) gradient rule.

    Subclasses implement `init_state`, `advance`, `init_traces`, `advance_traced`, `output` and
    `trace_grads`; the public `step`, `step_traced` and `grads` are defined here once.
    """

    input_size: int = eqx.field(static=True)
    hidden_size: int = eqx.field(static=True)

    # -- what each cell defines -------------------------------------------------------------
    @abc.abstractmethod
    def init_state(self) -> PyTree:
        """State at an episode start."""

    @abc.abstractmethod
    def advance(self, state: PyTree, x: jax.Array) -> PyTree:
        """s_t = f(s_{t-1}, x_t), without traces."""

    @abc.abstractmethod
    def init_traces(self) -> PyTree:
        """Traces at an episode start (zero: s_0 does not depend on θ)."""

    @abc.abstractmethod
    def advance_traced(self, state: PyTree, traces: PyTree, x: jax.Array) -> tuple[PyTree, PyTree]:
        """(s_t, traces_t) from (s_{t-1}, traces_{t-1}, x_t); s_t equals `advance`'s."""

    @abc.abstractmethod
    def output(self, state: PyTree, x: jax.Array) -> jax.Array:
        """Real output features y_t ∈ R^O read by the heads."""

    @abc.abstractmethod
    def trace_grads(self, traces: PyTree, d_state: PyTree) -> eqx.Module:
        """Σ_k d_state_k · ∂s_k/∂θ from the traces, as a cell-shaped PyTree (zeros where untraced)."""

    @property
    def output_size(self) -> int:
        return self.hidden_size

    @property
    def exact(self) -> bool:
        """Whether `grads` is the exact gradient (RTRL) or an approximation (RFLO)."""
        return True

    def project(self) -> OnlineCell:
        """Map parameters back into their valid set after an update (identity unless overridden)."""
        return self

    # -- shared ---------------------------------------------------------------------------------
    def step(self, state: PyTree, x: jax.Array, reset: jax.Array | bool = False):
        """One plain step. Returns (s_t, y_t)."""
        state = where_reset(reset, self.init_state(), state)
        state = self.advance(state, x)
        return state, self.output(state, x)

    def step_traced(self, state: PyTree, traces: PyTree, x: jax.Array, reset: jax.Array | bool = False):
        """One step with the trace update. Returns (s_t, traces_t, y_t)."""
        state = where_reset(reset, self.init_state(), state)
        traces = where_reset(reset, self.init_traces(), traces)
        state, traces = self.advance_traced(state, traces, x)
        return state, traces, self.output(state, x)

    def grads(self, state: PyTree, traces: PyTree, x: jax.Array, dy: jax.Array) -> eqx.Module:
        """dL_t/dθ given dy = dL_t/dy_t, for the state and traces returned by `step_traced` at x_t."""
        _, pullback = jax.vjp(lambda cell, s: cell.output(s, x), self, state)
        direct, d_state = pullback(dy)
        return jax.tree.map(jnp.add, direct, self.trace_grads(traces, d_state))
