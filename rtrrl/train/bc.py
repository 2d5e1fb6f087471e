"""Behaviour cloning of a recurrent tanh-Gaussian policy from demonstrations (SPEC §2.4).

    L = −(1/T) Σ_t log π(a_t | x_{≤t})  +  η_rec (1/T) Σ_t ‖o_t − ô_t‖²      (the second term with an autoencoder)

over windows of `seq_len` consecutive frames, each starting from a fresh recurrent state, by BPTT through
the cell's plain step, with Adam. Validation is by time: the last `val_fraction` of the recorded frames.
Demonstrated actions map to the pre-squash u = atanh(2(a − low)/(high − low) − 1), clipped inside the box.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from rtrrl.networks import RecurrentNet
from rtrrl.policy import TanhGaussian


@dataclass(frozen=True)
class BCConfig:
    epochs: int = 20
    lr: float = 1e-3
    seq_len: int = 32
    batch_size: int = 16
    val_fraction: float = 0.1
    rec_weight: float = 1.0  # η_rec (used when the model has a decoder)
    action_margin: float = 1e-3  # demonstrated actions are clipped this far inside the box
    keep_best: bool = False  # return the model of the epoch with the lowest validation loss, not the last

    def __post_init__(self):
        if self.epochs < 1 or self.seq_len < 1 or self.batch_size < 1:
            raise ValueError("epochs, seq_len and batch_size must be ≥ 1")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")


class BCModel(eqx.Module):
    """Optional encoder (o → x) and decoder around the recurrent actor.

    A decoder provides `reconstruction_error(o, x)` (e.g. `rtrrl.autoencoder.PooledDecoder`). Integer
    observations are scaled by `int_scale` (1/255 for 8-bit camera frames, 1 for binary event frames).
    """

    actor: RecurrentNet
    encoder: eqx.Module | None = None
    decoder: eqx.Module | None = None
    int_scale: float = eqx.field(static=True, default=1.0 / 255.0)

    def prepare(self, obs: jax.Array) -> jax.Array:
        """Observation → float32 model input (integers scaled by `int_scale`, floats unchanged)."""
        obs = jnp.asarray(obs)
        return obs.astype(jnp.float32) * self.int_scale if jnp.issubdtype(obs.dtype, jnp.integer) else obs

    def encode(self, obs: jax.Array) -> jax.Array:
        obs = self.prepare(obs)
        return obs if self.encoder is None else self.encoder(obs)


def actions_to_u(policy: TanhGaussian, actions: np.ndarray, margin: float) -> np.ndarray:
    low, high = np.asarray(policy.low), np.asarray(policy.high)
    unit = 2.0 * (np.asarray(actions, np.float64) - low) / (high - low) - 1.0
    return np.arctanh(np.clip(unit, -1.0 + margin, 1.0 - margin)).astype(np.float32)


def windows(episodes: Sequence[tuple[np.ndarray, np.ndarray]], seq_len: int, val_fraction: float):
    """Split the recording by time (the last `val_fraction` of all frames validate), then cut into windows.

    Returns ((obs (N, L, ...), u (N, L, A)) for training, the same or None for validation).
    """

    def cut(obs, u):
        n = len(obs) // seq_len
        return obs[: n * seq_len].reshape(n, seq_len, *obs.shape[1:]), u[: n * seq_len].reshape(n, seq_len, *u.shape[1:])

    total = sum(len(obs) for obs, _ in episodes)
    split_at, seen = int(round(total * (1.0 - val_fraction))), 0
    train, val = [], []
    for obs, u in episodes:
        split = min(max(split_at - seen, 0), len(obs))
        seen += len(obs)
        train.append(cut(obs[:split], u[:split]))
        val.append(cut(obs[split:], u[split:]))
    stack = lambda parts: tuple(np.concatenate(p) for p in zip(*parts))
    train, val = stack(train), stack(val)
    return train, (val if len(val[0]) else None)


def window_loss(model: BCModel, policy: TanhGaussian, obs, u, rec_weight: float):
    """Mean BC loss of one window (L, ...) and its two terms."""
    xs = jax.vmap(model.encode)(obs)

    def body(state, x):
        return model.actor.step(state, x)

    _, zs = jax.lax.scan(body, model.actor.cell.init_state(), xs)
    nll = -jnp.mean(jax.vmap(policy.log_prob)(zs, u))
    if model.decoder is None:
        return nll, (nll, jnp.zeros(()))
    rec = jnp.mean(jax.vmap(model.decoder.reconstruction_error)(jax.vmap(model.prepare)(obs), xs))
    return nll + rec_weight * rec, (nll, rec)


def train_bc(
    model: BCModel,
    policy: TanhGaussian,
    episodes: Sequence[tuple[np.ndarray, np.ndarray]],
    config: BCConfig,
    *,
    key: jax.Array,
    on_epoch: Callable[[int, dict], None] | None = None,
) -> tuple[BCModel, list[dict]]:
    """Fit `model` to demonstrations [(obs (T, ...), actions (T, A)), ...]; returns (model, per-epoch history).

    With `config.keep_best` (and a validation split) the returned model is the one after the epoch with the
    lowest validation loss; that epoch's history row has "best": True.
    """
    episodes = [(np.asarray(o), actions_to_u(policy, a, config.action_margin)) for o, a in episodes]
    (obs_tr, u_tr), val = windows(episodes, config.seq_len, config.val_fraction)
    if len(obs_tr) == 0:
        raise ValueError(f"no training window of {config.seq_len} frames: demonstrations are too short")
    optimizer = optax.adam(config.lr)
    opt_state = optimizer.init(eqx.filter(model, eqx.is_inexact_array))

    def batch_loss(m, obs, u):
        losses, parts = jax.vmap(lambda o, a: window_loss(m, policy, o, a, config.rec_weight))(obs, u)
        return jnp.mean(losses), jax.tree.map(jnp.mean, parts)

    @eqx.filter_jit
    def train_step(m, opt_state, obs, u):
        (loss, parts), grads = eqx.filter_value_and_grad(batch_loss, has_aux=True)(m, obs, u)
        updates, opt_state = optimizer.update(grads, opt_state, eqx.filter(m, eqx.is_inexact_array))
        m = eqx.apply_updates(m, updates)
        return eqx.tree_at(lambda mm: mm.actor, m, m.actor.project()), opt_state, loss, parts

    evaluate = eqx.filter_jit(batch_loss)
    history, best = [], None
    for epoch in range(config.epochs):
        key, k = jax.random.split(key)
        order = np.asarray(jax.random.permutation(k, len(obs_tr)))
        train_losses = []
        for start in range(0, len(order), config.batch_size):
            idx = order[start : start + config.batch_size]
            model, opt_state, loss, _ = train_step(model, opt_state, jnp.asarray(obs_tr[idx]), jnp.asarray(u_tr[idx]))
            train_losses.append(float(loss))
        row = {"epoch": epoch, "train_loss": float(np.mean(train_losses))}
        if val is not None:
            loss, (nll, rec) = evaluate(model, jnp.asarray(val[0]), jnp.asarray(val[1]))
            row |= {"val_loss": float(loss), "val_nll": float(nll), "val_rec": float(rec)}
        if not np.isfinite(row["train_loss"]):
            raise FloatingPointError(f"behaviour cloning diverged at epoch {epoch} (train loss {row['train_loss']})")
        history.append(row)
        if config.keep_best and val is not None and (best is None or row["val_loss"] < history[best[0]]["val_loss"]):
            best = (epoch, model)
        if on_epoch is not None:
            on_epoch(epoch, row)
    if best is None:
        return model, history
    history[best[0]]["best"] = True
    return best[1], history
