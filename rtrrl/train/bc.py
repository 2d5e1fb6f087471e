"""Behaviour cloning of a recurrent tanh-Gaussian policy from demonstrations (docs/design.md § Pretraining).

    L = −(1/T) Σ_t log π(a_t | x_{≤t})  +  η_rec (1/T) Σ_t ‖o_t − ô_t‖²      (the second term with an autoencoder)

over windows of `seq_len` consecutive frames by BPTT through the cell's plain step, with Adam. Validation is
by time: the last `val_fraction` of the recorded frames.

Where a window starts (`carry_state`): from a fresh state, or (True) from the state the actor reaches
when it runs through its recording from the start up to the window, recomputed with the current weights
before every epoch and held constant (truncated BPTT with stored states). One pass through the recording,
with the weights after an epoch, serves both that epoch's validation and the next epoch's training windows;
it encodes `ENCODE_CHUNK` frames per call (together 1.55× faster cloning than two passes encoding whole
recordings: docs/benchmarks.md). In closed loop the policy runs
1000 steps from one reset; windows that always start from zero never show it the states it reaches after
more than `seq_len` steps (the LRU keeps memory for ≈ 1/(1 − |λ|) ≤ 100 steps).

Augmentation (`shift`): every training window of frames is translated by one random offset in
[−shift, shift]² (edge pixels repeated), the same for all its frames so that no motion is invented. In
CarRacing the car is drawn into the frame, so the road moves with the car and the demonstrated action
still fits the picture.

Model selection (`keep_best`): the epoch with the best score, e.g. the closed-loop return on validation
tracks (`rtrrl.train.closed_loop.closed_loop_score`). Measured on CarRacing: the clones' closed-loop return
swings by hundreds from one epoch to the next while the validation NLL only rises.

Demonstrated actions map to the pre-squash u = atanh(a / m) (the policy's symmetric box, m = max |a|),
clipped `action_margin` inside it. With `censor_low` (the environment's lower action bound), a demonstrated
a_d at that bound is what the environment made of every u_d ≤ atanh(low_d / m_d): it is fitted as that
event, log Φ((atanh(low_d / m_d) − μ_d)/σ_d) (`TanhGaussian.censored_log_prob`), not as the point u_d.
CarRacing's pedals at rest (a = 0 of [0, 1]) then put μ below 0 by a margin in σ, so that the sampled
policy rests its pedals as the demonstrator did, instead of pressing them half the time with |u| ~ σ.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from rtrrl.model import BCModel
from rtrrl.policy import TanhGaussian


class DemosTooShort(ValueError):
    """The demonstrations hold no training window of `seq_len` frames."""


@dataclass(frozen=True)
class BCConfig:
    epochs: int = 20
    lr: float = 1e-3
    seq_len: int = 32
    batch_size: int = 16
    val_fraction: float = 0.1
    rec_weight: float = 1.0  # η_rec (used when the model has a decoder)
    action_margin: float = 1e-3  # demonstrated actions are clipped this far inside the box
    keep_best: bool = False  # return the model of the epoch with the best score (see `train_bc`), not the last
    select_from: int = 1  # with keep_best: score after epoch `select_from` (1-based), then every `select_every`
    select_every: int = 1
    carry_state: bool = True  # windows start from the state reached along the recording, not from zero
    shift: int = 0  # augmentation: each training window of frames moves by up to ± shift pixels (0: off)
    censor_low: tuple[float, ...] | None = None  # the environment's lower action bound: actions at it are censored

    def __post_init__(self):
        if self.epochs < 1 or self.seq_len < 1 or self.batch_size < 1:
            raise ValueError("epochs, seq_len and batch_size must be ≥ 1")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.shift < 0:
            raise ValueError(f"shift must be ≥ 0, got {self.shift}")
        if self.select_from < 1 or self.select_every < 1:
            raise ValueError("select_from and select_every must be ≥ 1")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")


def actions_to_u(policy: TanhGaussian, actions: np.ndarray, margin: float) -> np.ndarray:
    return policy.unsquash(actions, margin).astype(np.float32)


def bc_targets(policy: TanhGaussian, actions: np.ndarray, margin: float, censor_low=None) -> np.ndarray:
    """(T, 2A) float32: u = atanh(a / m) per frame, then 1 where the dimension is censored (a_d ≤ low_d, with
    low_d > −m_d: the environment clips there), else 0. A censored u_d holds the bound's atanh(low_d / m_d)."""
    actions = np.asarray(actions, np.float64)
    censored = np.zeros(actions.shape, bool)
    if censor_low is not None:
        low = np.broadcast_to(np.asarray(censor_low, np.float64), actions.shape)
        censored = (low > -np.asarray(policy.scale)) & (actions <= low + 1e-6)
        actions = np.where(censored, low, actions)
    return np.concatenate([actions_to_u(policy, actions, margin), censored.astype(np.float32)], axis=-1)


def windows(episodes: Sequence[tuple[np.ndarray, np.ndarray]], seq_len: int, val_fraction: float):
    """Split the recording by time (the last `val_fraction` of all frames validate), then cut into windows.

    Returns ((obs (N, L, ...), u (N, L, A), starts (N, 2)) for training, the same or None for validation);
    starts[n] = (episode index, first frame) of window n.
    """

    def cut(e, obs, u, first):
        n = len(obs) // seq_len
        starts = np.stack([np.full(n, e), first + seq_len * np.arange(n)], axis=1).astype(np.int64)
        return (obs[: n * seq_len].reshape(n, seq_len, *obs.shape[1:]),
                u[: n * seq_len].reshape(n, seq_len, *u.shape[1:]), starts)

    total = sum(len(obs) for obs, _ in episodes)
    split_at, seen = int(round(total * (1.0 - val_fraction))), 0
    train, val = [], []
    for e, (obs, u) in enumerate(episodes):
        split = min(max(split_at - seen, 0), len(obs))
        seen += len(obs)
        train.append(cut(e, obs[:split], u[:split], 0))
        val.append(cut(e, obs[split:], u[split:], split))
    stack = lambda parts: tuple(np.concatenate(p) for p in zip(*parts))
    train, val = stack(train), stack(val)
    return train, (val if len(val[0]) else None)


#: Frames per call of the encoder in the passes without a gradient. On one CPU core XLA's convolutions run ≈ 2.3×
#: faster per frame on 64 frames (the training step's 2 windows × 32) than on a 1000-frame recording at once.
ENCODE_CHUNK = 64


@eqx.filter_jit
def _encode(model: BCModel, obs: jax.Array) -> jax.Array:
    return jax.vmap(model.encode)(obs)


def encode_frames(model: BCModel, obs) -> jax.Array:
    """(T, ...) observations → (T, D) network inputs, `ENCODE_CHUNK` frames per call (the last chunk padded, so
    that one program serves every length)."""
    obs = jnp.asarray(obs)
    pad = -len(obs) % ENCODE_CHUNK
    padded = jnp.concatenate([obs, jnp.zeros((pad, *obs.shape[1:]), obs.dtype)]) if pad else obs
    chunks = [_encode(model, padded[i : i + ENCODE_CHUNK]) for i in range(0, len(padded), ENCODE_CHUNK)]
    return jnp.concatenate(chunks)[: len(obs)]


@eqx.filter_jit
def _states_before(actor, xs: jax.Array):
    """The actor's state before each of the inputs xs (T, D), from a fresh state: (T, ...) leaves."""

    def body(state, x):
        new, _ = actor.step(state, x)
        return new, state

    return jax.lax.scan(body, actor.cell.init_state(), xs)[1]


def recording_states(model: BCModel, episodes: Sequence[tuple[np.ndarray, np.ndarray]], starts: np.ndarray):
    """The actor's state just before frame t of episode e, for each (e, t) in `starts`, running each recording
    from a fresh state (no gradient). A PyTree with a leading axis of len(starts), in the order of `starts`."""
    picked, order = [], []
    for e in np.unique(starts[:, 0]):
        rows = np.flatnonzero(starts[:, 0] == e)
        frames = jnp.asarray(starts[rows, 1])
        states = _states_before(model.actor, encode_frames(model, episodes[e][0]))
        picked.append(jax.tree.map(lambda a, frames=frames: a[frames], states))
        order.append(rows)
    back = jnp.asarray(np.argsort(np.concatenate(order)))  # grouped by episode → the order of `starts`
    return jax.tree.map(lambda *leaves: jnp.concatenate(leaves)[back], *picked)


def shifted(obs: jax.Array, shift: int, key: jax.Array) -> jax.Array:
    """Frames (L, H, W, C) translated by one random offset in [−shift, shift]², edges repeated."""
    L, H, W, C = obs.shape
    padded = jnp.pad(obs, ((0, 0), (shift, shift), (shift, shift), (0, 0)), mode="edge")
    dy, dx = jax.random.randint(key, (2,), 0, 2 * shift + 1)
    return jax.lax.dynamic_slice(padded, (0, dy, dx, 0), (L, H, W, C))


def window_loss(model: BCModel, policy: TanhGaussian, obs, targets, rec_weight: float, state0=None):
    """Mean BC loss of one window (L, ...) from the recurrent state `state0` (None: a fresh one), and its terms.
    `targets` (L, 2A) are `bc_targets`."""
    xs = jax.vmap(model.encode)(obs)

    def body(state, x):
        return model.actor.step(state, x)

    state0 = model.actor.cell.init_state() if state0 is None else jax.lax.stop_gradient(state0)
    _, zs = jax.lax.scan(body, state0, xs)
    u, censored = jnp.split(targets, 2, axis=-1)
    nll = -jnp.mean(jax.vmap(policy.censored_log_prob)(zs, u, censored > 0.5))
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
    score: Callable[[BCModel], float] | None = None,
) -> tuple[BCModel, list[dict]]:
    """Fit `model` to demonstrations [(obs (T, ...), actions (T, A)), ...]; returns (model, per-epoch history).

    With `config.keep_best` the returned model is the one with the highest score among the scored epochs
    (after epoch `select_from`, every `select_every` epochs, and the last; none if that is only the last):
    `score(model)` (e.g. a closed-loop return on validation tracks), or without it −(validation loss). Scored rows carry
    "score"; the kept one has "best": True.
    """
    episodes = [(np.asarray(o), bc_targets(policy, a, config.action_margin, config.censor_low)) for o, a in episodes]
    (obs_tr, targets_tr, starts_tr), val = windows(episodes, config.seq_len, config.val_fraction)
    if len(obs_tr) == 0:
        longest = max(len(o) for o, _ in episodes)
        raise DemosTooShort(f"no training window of seq_len {config.seq_len} frames: the longest of "
                            f"{len(episodes)} demonstration(s) has {longest} frames, "
                            f"{1.0 - config.val_fraction:.0%} of them train")
    optimizer = optax.adam(config.lr)
    opt_state = optimizer.init(eqx.filter(model, eqx.is_inexact_array))

    def batch_loss(m, obs, targets, state0):
        one_window = lambda o, t, s0: window_loss(m, policy, o, t, config.rec_weight, s0)
        losses, parts = jax.vmap(one_window)(obs, targets, state0)
        return jnp.mean(losses), jax.tree.map(jnp.mean, parts)

    split = lambda states, part: jax.tree.map(lambda a: a[part], states)

    starts = starts_tr if val is None else np.concatenate([starts_tr, val[2]])
    n_train = len(starts_tr)

    def start_states(m):
        """The start states of the training windows, then of the validation ones, under the weights of `m`."""
        if config.carry_state:
            return recording_states(m, episodes, starts)
        return jax.tree.map(lambda a: jnp.broadcast_to(a, (len(starts), *a.shape)), m.actor.cell.init_state())

    frames = obs_tr.ndim == 5  # (N, L, H, W, C)

    @eqx.filter_jit
    def train_step(m, opt_state, obs, targets, state0, key):
        if config.shift > 0 and frames:
            obs = jax.vmap(lambda o, k: shifted(o, config.shift, k))(obs, jax.random.split(key, len(obs)))
        (loss, parts), grads = eqx.filter_value_and_grad(batch_loss, has_aux=True)(m, obs, targets, state0)
        updates, opt_state = optimizer.update(grads, opt_state, eqx.filter(m, eqx.is_inexact_array))
        m = eqx.apply_updates(m, updates)
        return eqx.tree_at(lambda mm: mm.actor, m, m.actor.project()), opt_state, loss, parts

    evaluate = eqx.filter_jit(batch_loss)
    history, best = [], None
    scored = {config.epochs - 1} | set(range(config.select_from - 1, config.epochs, config.select_every))
    if not config.keep_best or len(scored) == 1:
        scored = set()  # nothing to choose from: the last epoch, unscored
    states = start_states(model)
    for epoch in range(config.epochs):
        key, k, k_shift = jax.random.split(key, 3)
        order = np.asarray(jax.random.permutation(k, len(obs_tr)))
        states_tr = split(states, slice(0, n_train))
        train_losses = []
        for start in range(0, len(order), config.batch_size):
            idx = order[start : start + config.batch_size]
            state0 = jax.tree.map(lambda a, idx=idx: a[idx], states_tr)
            model, opt_state, loss, _ = train_step(model, opt_state, jnp.asarray(obs_tr[idx]),
                                                   jnp.asarray(targets_tr[idx]), state0,
                                                   jax.random.fold_in(k_shift, start))
            train_losses.append(float(loss))
        row = {"epoch": epoch, "train_loss": float(np.mean(train_losses)), "time": time.time()}
        if val is not None or epoch + 1 < config.epochs:
            states = start_states(model)  # the trained weights': this validation's and the next epoch's
        if val is not None:
            loss, (nll, rec) = evaluate(model, jnp.asarray(val[0]), jnp.asarray(val[1]),
                                        split(states, slice(n_train, None)))
            row |= {"val_loss": float(loss), "val_nll": float(nll), "val_rec": float(rec)}
        if not np.isfinite(row["train_loss"]):
            raise FloatingPointError(f"behaviour cloning diverged at epoch {epoch} (train loss {row['train_loss']})")
        history.append(row)
        if epoch in scored and (score is not None or val is not None):
            row["score"] = float(score(model)) if score is not None else -row["val_loss"]
            if best is None or row["score"] >= history[best[0]]["score"]:
                best = (epoch, model)
        if on_epoch is not None:
            on_epoch(epoch, row)
    if best is None:
        return model, history
    history[best[0]]["best"] = True
    return best[1], history
