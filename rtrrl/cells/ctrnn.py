"""Continuous-time RNN (Funahashi & Nakamura 1993) with RFLO or exact RTRL.

    ξ_t = [x_t; h_{t-1}; 1] ∈ R^Z (Z = I + H + 1),   u_t = W ξ_t,   W ∈ R^{H×Z},   τ ∈ R^H, τ ≥ 1
    h_t = h_{t-1} + (dt/τ) ⊙ (tanh(u_t) − h_{t-1})                       (Euler step)

Traces (hidden axis first):

* ``rule="rflo"`` (Murray 2019; O(H·Z) memory) keeps only the local terms:
      J^W[i, j] ← (1 − dt/τ_i) J^W[i, j] + (dt/τ_i) tanh'(u_i) ξ_j          shape (H, Z)
      J^τ[i]    ← (1 − dt/τ_i) J^τ[i]    + (dt/τ_i²) (h_{t-1,i} − tanh u_i)   shape (H,)
  and ∂L/∂W_ij ≈ ε_i J^W[i, j], ∂L/∂τ_i ≈ ε_i J^τ[i]. In the agent, ε arrives through a fixed random
  feedback matrix instead of the readout's transpose (feedback alignment).
* ``rule="rtrl"`` (exact, O(H²·Z) memory): J[k, ...] = ∂h_k/∂θ, propagated with the full Jacobian
      D = ∂h_t/∂h_{t-1} = diag(1 − dt/τ) + diag((dt/τ) tanh'(u)) W_h,
      J^W ← D J^W + diag-block (dt/τ_k) tanh'(u_k) ξ_j,   J^τ ← D J^τ + diag(−(dt/τ²)(tanh u − h_{t-1})).
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp

from rtrrl.cells.base import OnlineCell

Rule = Literal["rflo", "rtrl"]


class CTRNN(OnlineCell):
    W: jax.Array  # (H, I + H + 1): input, recurrent and bias weights
    tau: jax.Array  # (H,), time constants ≥ 1
    dt: float = eqx.field(static=True)
    rule: str = eqx.field(static=True)

    def __init__(
        self,
        input_size: int,
        hidden_size: int,
        *,
        key: jax.Array,
        rule: Rule = "rflo",
        dt: float = 1.0,
        tau_range: tuple[float, float] = (1.0, 5.0),
        dtype=jnp.float32,
    ):
        if rule not in ("rflo", "rtrl"):
            raise ValueError(f"CTRNN rule must be 'rflo' or 'rtrl', got {rule!r}")
        k_w, k_tau = jax.random.split(key)
        fan_in = input_size + hidden_size
        W = jax.random.normal(k_w, (hidden_size, fan_in + 1), dtype) / jnp.sqrt(fan_in)
        self.W = W.at[:, -1].set(0.0)
        self.tau = jax.random.uniform(k_tau, (hidden_size,), dtype, *tau_range)
        self.input_size, self.hidden_size = input_size, hidden_size
        self.dt, self.rule = dt, rule

    @property
    def exact(self) -> bool:
        return self.rule == "rtrl"

    def project(self) -> CTRNN:
        return eqx.tree_at(lambda c: c.tau, self, jnp.maximum(self.tau, 1.0))

    def init_state(self) -> jax.Array:
        return jnp.zeros(self.hidden_size, self.W.dtype)

    def _pre(self, h, x):
        xi = jnp.concatenate([x, h, jnp.ones(1, h.dtype)])
        u = self.W @ xi
        return xi, jnp.tanh(u), self.dt / self.tau

    def advance(self, h, x):
        _, phi, a = self._pre(h, x)
        return h + a * (phi - h)

    def init_traces(self) -> dict:
        H, Z = self.W.shape
        if self.rule == "rflo":
            return {"W": jnp.zeros((H, Z), self.W.dtype), "tau": jnp.zeros(H, self.W.dtype)}
        return {"W": jnp.zeros((H, H, Z), self.W.dtype), "tau": jnp.zeros((H, H), self.W.dtype)}

    def advance_traced(self, h, traces, x):
        xi, phi, a = self._pre(h, x)
        h_new = h + a * (phi - h)
        gain = a * (1.0 - phi**2)  # (dt/τ) tanh'(u)
        local_W = gain[:, None] * xi[None, :]  # ∂h_i/∂W_ij, direct part
        local_tau = -(self.dt / self.tau**2) * (phi - h)  # ∂h_i/∂τ_i, direct part
        if self.rule == "rflo":
            leak = 1.0 - a
            return h_new, {
                "W": leak[:, None] * traces["W"] + local_W,
                "tau": leak * traces["tau"] + local_tau,
            }
        I, H = self.input_size, self.hidden_size
        D = jnp.diag(1.0 - a) + gain[:, None] * self.W[:, I : I + H]
        eye = jnp.eye(H, dtype=h.dtype)
        return h_new, {
            "W": jnp.einsum("kl,lij->kij", D, traces["W"]) + eye[:, :, None] * local_W[None, :, :],
            "tau": D @ traces["tau"] + jnp.diag(local_tau),
        }

    def output(self, h, x):
        return h

    def trace_grads(self, traces, d_state):
        if self.rule == "rflo":
            g_W, g_tau = d_state[:, None] * traces["W"], d_state * traces["tau"]
        else:
            g_W, g_tau = jnp.einsum("k,kij->ij", d_state, traces["W"]), d_state @ traces["tau"]
        return eqx.tree_at(lambda c: (c.W, c.tau), self, (g_W, g_tau))
