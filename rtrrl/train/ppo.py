"""Recurrent PPO fine-tuning, the baseline to RTRRL (docs/design.md § The PPO baseline): the same pretrained actor (encoder frozen),
a fresh recurrent critic of the same cell, one rollout per lap, then `epochs` passes of clipped-ratio updates.

Per lap of T steps the rollout stores the encoded inputs x_t, the pre-squash samples u_t, log π_old(u_t),
v̂_old(x_≤t), rewards, and both networks' recurrent states every `chunk` steps. Advantages are GAE(γ, λ),

    δ_t = r_t + γ v̂_{t+1} − v̂_t,   A_t = Σ_k (γλ)^k δ_{t+k},   R_t = A_t + v̂_t,

with v̂_T the critic's value of the last observation after a time-limit truncation and 0 after a
termination. The update replays each chunk from its stored states (truncated BPTT over `chunk` steps) and
minimises, over minibatches of chunks,

    L = −E[min(ρ A, clip(ρ, 1 ± ε) A)] − η_H E[H(π)] + β ‖θ_A − θ_pre‖² + ½ E[(v̂ − R)²],   ρ = π/π_old,

with A normalised over the lap, separate Adam optimisers for actor and critic and global-norm clipping. An
update whose loss or gradient is not finite is skipped and counted.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from rtrrl.agent import AgentConfig
from rtrrl.config import FinetuneConfig, PPOParams
from rtrrl.flat import Flattener
from rtrrl.guard import all_finite
from rtrrl.model import build_network
from rtrrl.networks import RecurrentNet
from rtrrl.policy import TanhGaussian
from rtrrl.train.finetune import LapRun, frozen_encoder
from rtrrl.train.online import EpisodeLog


#: RTRRL's defaults, which PPO shares ("the same hyperparameters").
_RTRRL = AgentConfig()


@dataclass(frozen=True)
class PPOConfig(PPOParams):
    """PPO's own settings (`rtrrl.config.PPOParams`: clip ε, epochs, chunk, minibatch, max_grad_norm) and those
    it shares with RTRRL: γ, λ of GAE, the learning rates, η_H and β."""

    gamma: float = _RTRRL.gamma
    lam: float = _RTRRL.lambda_actor
    actor_lr: float = _RTRRL.actor_lr.lr
    critic_lr: float = _RTRRL.critic_lr.lr
    entropy: float = _RTRRL.entropy  # η_H
    penalty: float = _RTRRL.penalty  # β of the parameter-change penalty on the actor

    def __post_init__(self):
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError("gamma and lam must be in [0, 1]")
        if not (self.clip > 0 and self.actor_lr >= 0 and self.critic_lr >= 0 and self.max_grad_norm > 0):
            raise ValueError("clip and max_grad_norm must be > 0, learning rates ≥ 0")
        if self.epochs < 1 or self.chunk < 1 or self.minibatch < 1:
            raise ValueError("epochs, chunk and minibatch must be ≥ 1")

    @classmethod
    def of(cls, finetune: FinetuneConfig, ppo: PPOParams) -> "PPOConfig":
        """The pipeline's PPO: params' `ppo` section with `finetune`'s shared values."""
        f = finetune
        return cls(**asdict(ppo), gamma=f.gamma, lam=f.lam, actor_lr=f.actor_lr, critic_lr=f.critic_lr,
                   entropy=f.entropy, penalty=f.penalty)


class PPOState(eqx.Module):
    actor: RecurrentNet
    critic: RecurrentNet
    actor_pre: RecurrentNet
    opt_actor: optax.OptState
    opt_critic: optax.OptState
    key: jax.Array
    skipped: jax.Array  # int32: minibatch updates skipped (non-finite)


def gae(rewards: np.ndarray, values: np.ndarray, bootstrap: float, gamma: float, lam: float):
    """(advantages A_t, returns R_t = A_t + v̂_t) of one episode; see the module docstring."""
    values_next = np.append(values[1:], bootstrap)
    deltas = rewards + gamma * values_next - values
    advantages = np.zeros_like(deltas)
    running = 0.0
    for t in range(len(deltas) - 1, -1, -1):
        running = deltas[t] + gamma * lam * running
        advantages[t] = running
    return advantages, advantages + values


def _stack(trees):
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)


def _squared_distance(a, b) -> jax.Array:
    leaves = jax.tree.leaves(jax.tree.map(lambda x, y: jnp.sum(jnp.abs(x - y) ** 2), a, b))
    return sum(leaves, jnp.zeros(()))


class PPO:
    """PPO for a pretrained `actor` with a frozen `encode` (observation → network input)."""

    def __init__(self, policy: TanhGaussian, config: PPOConfig, encode: Callable | None = None):
        self.policy, self.config = policy, config
        self.encode = encode or (lambda obs: jnp.asarray(obs, jnp.float32))
        clip = optax.clip_by_global_norm(config.max_grad_norm)
        self.opt_actor = optax.chain(clip, optax.adam(config.actor_lr))
        self.opt_critic = optax.chain(clip, optax.adam(config.critic_lr))
        self._act = jax.jit(self._act_impl)
        self._value = jax.jit(lambda critic, state, obs: critic.step(state, self.encode(obs))[1][0])
        self._update = jax.jit(self._update_impl)

    def init(self, key: jax.Array, actor: RecurrentNet, critic: RecurrentNet) -> PPOState:
        return PPOState(actor, critic, actor, self.opt_actor.init(eqx.filter(actor, eqx.is_inexact_array)),
                        self.opt_critic.init(eqx.filter(critic, eqx.is_inexact_array)), key,
                        jnp.zeros((), jnp.int32))

    # -- rollout ---------------------------------------------------------------------------------
    def _act_impl(self, actor, critic, states, obs, reset, key):
        x = self.encode(obs)
        a_state, z = actor.step(states[0], x, reset)
        c_state, v = critic.step(states[1], x, reset)
        u = self.policy.sample(key, z)
        return (a_state, c_state), x, u, self.policy.log_prob(z, u), v[0], self.policy.squash(u)

    def rollout(self, env, s: PPOState, obs, *, summed_info=(), record=None):
        """Drive one episode from its first observation `obs` with sampled actions; returns
        (s, rollout data for `update`, the episode's summary, its per-step `record(env, info)` trace).
        """
        L = self.config.chunk
        states = (s.actor.cell.init_state(), s.critic.cell.init_state())
        key, keys = jax.random.split(s.key)
        xs, us, logps, values, rewards, starts = [], [], [], [], [], []
        log, done, terminated = EpisodeLog(), False, False
        while not done:
            if log.steps % L == 0:
                starts.append(states)
            t0 = time.perf_counter()
            states, x, u, logp, v, action = self._act(s.actor, s.critic, states, jnp.asarray(obs), log.steps == 0,
                                                      jax.random.fold_in(keys, log.steps))
            action = np.asarray(action)
            t1 = time.perf_counter()
            obs, reward, terminated, truncated, info = env.step(action)
            log.env_seconds += time.perf_counter() - t1
            log.agent_seconds += t1 - t0
            if record is not None:
                log.trace.append(record(env, info))
            log.add(float(reward), info, summed_info)
            xs.append(x), us.append(u), logps.append(logp), values.append(v), rewards.append(float(reward))
            done = terminated or truncated
        t0 = time.perf_counter()
        bootstrap = 0.0 if terminated else float(self._value(s.critic, states[1], jnp.asarray(obs)))
        log.agent_seconds += time.perf_counter() - t0
        data = {"x": jnp.stack(xs), "u": jnp.stack(us), "logp": jnp.stack(logps),
                "value": np.asarray(jnp.stack(values), np.float64), "reward": np.asarray(rewards),
                "bootstrap": bootstrap, "starts": _stack(starts)}
        return eqx.tree_at(lambda m: m.key, s, key), data, log.summary(), log.trace

    # -- update ----------------------------------------------------------------------------------
    def chunks(self, data):
        """Chunked arrays (n + 1, L, ...) with a mask; chunk n is all padding (it fills short minibatches)."""
        c = self.config
        T, L = len(data["reward"]), c.chunk
        n = math.ceil(T / L)
        advantages, returns = gae(data["reward"], data["value"], data["bootstrap"], c.gamma, c.lam)
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

        def chunked(a):
            a = jnp.asarray(a)
            padded = jnp.zeros(((n + 1) * L, *a.shape[1:]), a.dtype).at[:T].set(a)
            return padded.reshape(n + 1, L, *a.shape[1:])

        starts = jax.tree.map(lambda a: jnp.concatenate([a, a[:1]]), data["starts"])
        return n, {
            "x": chunked(data["x"]), "u": chunked(data["u"]), "logp": chunked(data["logp"]),
            "adv": chunked(advantages.astype(np.float32)), "ret": chunked(returns.astype(np.float32)),
            "mask": chunked(np.ones(T, np.float32)), "starts": starts,
        }

    def replay(self, actor, critic, batch):
        """Head outputs z (M, L, 2A) and values (M, L) of minibatch chunks, replayed from their stored states."""

        def chunk(a0, c0, x):
            def body(carry, x_t):
                a, h = carry
                a, z = actor.step(a, x_t)
                h, v = critic.step(h, x_t)
                return (a, h), (z, v[0])

            return jax.lax.scan(body, (a0, c0), x)[1]

        a0, c0 = batch["starts"]
        return jax.vmap(chunk)(a0, c0, batch["x"])

    def _loss(self, nets, actor_pre, batch):
        actor, critic = nets
        c, policy = self.config, self.policy
        z, v = self.replay(actor, critic, batch)
        logp = jax.vmap(jax.vmap(policy.log_prob))(z, batch["u"])
        ratio = jnp.exp(logp - batch["logp"])
        adv = batch["adv"]
        surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - c.clip, 1.0 + c.clip) * adv)
        entropy = jax.vmap(jax.vmap(policy.entropy))(z)
        mask = batch["mask"]
        mean = lambda a: jnp.sum(a * mask) / jnp.maximum(jnp.sum(mask), 1.0)
        actor_loss = -mean(surrogate) - c.entropy * mean(entropy) + c.penalty * _squared_distance(actor, actor_pre)
        critic_loss = 0.5 * mean((v - batch["ret"]) ** 2)
        metrics = {"value_loss": critic_loss, "entropy": mean(entropy), "approx_kl": mean(batch["logp"] - logp),
                   "clip_fraction": mean((jnp.abs(ratio - 1.0) > c.clip).astype(jnp.float32))}
        return actor_loss + critic_loss, metrics

    def _update_impl(self, s: PPOState, batch):
        nets = (s.actor, s.critic)
        (loss, metrics), grads = eqx.filter_value_and_grad(self._loss, has_aux=True)(nets, s.actor_pre, batch)
        g_actor, g_critic = grads
        up_a, opt_a = self.opt_actor.update(g_actor, s.opt_actor, eqx.filter(s.actor, eqx.is_inexact_array))
        up_c, opt_c = self.opt_critic.update(g_critic, s.opt_critic, eqx.filter(s.critic, eqx.is_inexact_array))
        actor = eqx.apply_updates(s.actor, up_a).project()
        critic = eqx.apply_updates(s.critic, up_c).project()
        new = (actor, critic, opt_a, opt_c)
        ok = all_finite(eqx.filter((loss, grads, new), eqx.is_inexact_array))
        old = (s.actor, s.critic, s.opt_actor, s.opt_critic)
        actor, critic, opt_a, opt_c = jax.tree.map(lambda n, o: jnp.where(ok, n, o), new, old)
        s = PPOState(actor, critic, s.actor_pre, opt_a, opt_c, s.key, s.skipped + (~ok).astype(jnp.int32))
        return s, metrics

    def update(self, s: PPOState, data) -> tuple[PPOState, dict]:
        """`epochs` passes of minibatch updates over one rollout; returns (s, mean update metrics)."""
        c = self.config
        n, chunks = self.chunks(data)
        key, k = jax.random.split(s.key)
        rng = np.random.default_rng(int(jax.random.randint(k, (), 0, 2**31 - 1)))
        s = eqx.tree_at(lambda m: m.key, s, key)
        logs = []
        for _ in range(c.epochs):
            order = rng.permutation(n)
            for begin in range(0, n, c.minibatch):
                idx = order[begin : begin + c.minibatch]
                idx = np.concatenate([idx, np.full(c.minibatch - len(idx), n)])  # pad with the empty chunk
                s, metrics = self._update(s, jax.tree.map(lambda a: a[idx], chunks))
                logs.append(metrics)
        means = {f"mean_{k}": float(np.mean([float(m[k]) for m in logs])) for k in logs[0]}
        return s, means


def ppo_finetune(
    env,
    spec,
    model,
    config: PPOConfig,
    folder,
    *,
    laps: int,
    seed: int = 0,
    track_seed: int | None = None,
    summed_info: tuple[str, ...] = (),
    record: Callable | None = None,
    summarise_trace: Callable | None = None,
    step_counter: Callable | None = None,
    on_lap: Callable[[dict], None] | None = None,
    progress: bool = True,
) -> list[dict]:
    """PPO counterpart of `rtrrl.train.finetune.finetune` (same arguments, run folder and resume): one rollout
    and one update per lap; the checkpoint after a lap holds the actor, critic and both optimisers.
    """
    ppo = PPO(spec.policy, config, frozen_encoder(model))
    k_critic, k_run = jax.random.split(jax.random.PRNGKey(seed))
    critic = build_network(spec.cell, spec.input_size, spec.hidden, 1, k_critic, spec.cell_options)
    state = ppo.init(k_run, model.actor, critic)
    flat = Flattener.of(state)
    run = LapRun(folder, laps, env=env, step_counter=step_counter, desc=f"ppo {spec.cell}", on_lap=on_lap,
                 progress=progress, summarise_trace=summarise_trace)
    if run.buffers is not None:
        state = flat.unpack(run.buffers)
    obs, _ = env.reset(seed=seed if track_seed is None else track_seed)
    for _ in range(run.remaining):
        state, data, summary, trace = ppo.rollout(env, state, obs, summed_info=summed_info, record=record)
        t0 = time.perf_counter()
        state, metrics = ppo.update(state, data)
        summary["agent_seconds"] += time.perf_counter() - t0
        summary |= metrics | {"skipped_updates": int(state.skipped)}
        run.lap_done(summary, trace, flat.pack(state))
        obs, _ = env.reset(seed=track_seed)
    return run.finish(spec, model, state.actor, {"stage": "ppo", "seed": seed})
