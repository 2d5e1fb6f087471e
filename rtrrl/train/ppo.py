"""Recurrent PPO fine-tuning, the baseline to RTRRL (docs/design.md § The PPO baseline): the same pretrained actor
(encoder frozen), a fresh recurrent critic of the same cell, one rollout per lap, then `epochs` passes of clipped-ratio
updates.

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
from collections.abc import Callable
from dataclasses import asdict, dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from rtrrl.agent import AgentConfig
from rtrrl.config import FinetuneConfig, PPOParams
from rtrrl.flat import Flattener
from rtrrl.model import build_network
from rtrrl.networks import RecurrentNet
from rtrrl.policy import TanhGaussian
from rtrrl.train.lap_run import frozen_encoder, run_laps
from rtrrl.train.online import run_episodes

#: RTRRL's defaults, which PPO shares ("the same hyperparameters").
_RTRRL = AgentConfig()


@dataclass(frozen=True)
class PPOConfig(PPOParams):
    """PPO's own settings (`rtrrl.config.PPOParams`: clip ε, epochs, chunk, minibatch, max_grad_norm) and those
    it shares with RTRRL: γ, λ of GAE, the learning rates, η_H and β."""

    gamma: float = _RTRRL.gamma
    lam: float = _RTRRL.lambda_actor
    actor_lr: float = _RTRRL.actor_optimizer.schedule.lr
    critic_lr: float = _RTRRL.critic_optimizer.schedule.lr
    entropy: float = _RTRRL.entropy  # η_H
    penalty: float = _RTRRL.penalty  # β of the parameter-change penalty on the actor
    sigma_max: float | None = _RTRRL.sigma_max  # σ cap of the behaviour policy (None: the model's)

    def __post_init__(self):
        if not (0.0 <= self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError("gamma and lam must be in [0, 1]")
        if not (self.clip > 0 and self.actor_lr >= 0 and self.critic_lr >= 0 and self.max_grad_norm > 0):
            raise ValueError("clip and max_grad_norm must be > 0, learning rates ≥ 0")
        if self.epochs < 1 or self.chunk < 1 or self.minibatch < 1:
            raise ValueError("epochs, chunk and minibatch must be ≥ 1")

    @classmethod
    def of(cls, finetune: FinetuneConfig, ppo: PPOParams) -> PPOConfig:
        """The pipeline's PPO: params' `ppo` section with `finetune`'s shared values (the paper's "same
        hyperparameters"). `finetune.noise_correlation`, `score` and `encoder` are RTRRL's and not among them: PPO's
        clipped ratio assumes white noise, which it samples whatever ρ is, and it takes its own gradient behind the
        frozen encoder."""
        f = finetune
        return cls(**asdict(ppo), gamma=f.gamma, lam=f.lam, actor_lr=f.actor_lr, critic_lr=f.critic_lr,
                   entropy=f.entropy, penalty=f.penalty, sigma_max=f.sigma_max)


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

    def rollout(self, env, s: PPOState, *, seed: int | None = None, summed_info=(), record=None):
        """Drive one episode from `env.reset(seed=seed)` with sampled actions; returns (s, rollout data for
        `update`, the episode's summary, its per-step `record(env, info)` trace)."""
        driver, episode = PPOLearner(self, s, learn=False), []
        run_episodes(env, driver, lambda i: seed, episodes=1, reset_after_last=False, summed_info=summed_info,
                     record=record, on_episode=lambda i, summary, log: episode.extend([summary, log.trace]))
        return driver.state, driver.data, *episode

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
        # one reduction per leaf: `rtrrl.guard.all_finite`'s concatenation changes how XLA fuses the update, and
        # with it the last bits of some updated parameters
        leaves = jax.tree.leaves(eqx.filter((loss, grads, new), eqx.is_inexact_array))
        ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))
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
                s, metrics = self._update(s, jax.tree.map(lambda a, idx=idx: a[idx], chunks))
                logs.append(metrics)
        means = {f"mean_{k}": float(np.mean([float(m[k]) for m in logs])) for k in logs[0]}
        return s, means


class PPOLearner:
    """PPO as a `Driver` (rtrrl.train.online): per episode it stores the encoded inputs x_t, the samples u_t,
    log π_old(u_t), v̂_old, rewards and both networks' recurrent states every `chunk` steps; at the episode's end
    it bootstraps (v̂ of the last observation after a truncation, 0 after a termination) and, with `learn`,
    updates (`PPO.update`)."""

    metric_names, gamma = (), 1.0

    def __init__(self, ppo: PPO, state: PPOState, learn: bool = True):
        self.ppo, self.state, self.learn = ppo, state, learn

    @property
    def buffers(self):
        return Flattener.of(self.state).pack(self.state)

    @property
    def actor(self) -> RecurrentNet:
        return self.state.actor

    def begin(self, obs):
        s = self.state
        self.states = (s.actor.cell.init_state(), s.critic.cell.init_state())
        key, self.keys = jax.random.split(s.key)
        self.state = eqx.tree_at(lambda m: m.key, s, key)
        self.steps = {name: [] for name in ("x", "u", "logp", "value", "reward", "starts")}
        return self._act(obs)

    def _act(self, obs):
        s, t, stored = self.state, len(self.steps["x"]), self.steps
        if t % self.ppo.config.chunk == 0:
            stored["starts"].append(self.states)
        self.states, x, u, logp, v, action = self.ppo._act(s.actor, s.critic, self.states, np.asarray(obs), t == 0,
                                                           jax.random.fold_in(self.keys, t))
        for name, value in (("x", x), ("u", u), ("logp", logp), ("value", v)):
            stored[name].append(value)
        return action

    def resume(self, obs):
        """A checkpoint is taken after a lap's update, before the next lap begins: begin it."""
        return self.begin(obs)

    def step(self, obs, reward, terminated, truncated, obs_start):
        self.steps["reward"].append(reward)
        if not (terminated or truncated):
            return self._act(obs), None
        self.bootstrap = (0.0 if terminated
                          else float(self.ppo._value(self.state.critic, self.states[1], np.asarray(obs))))
        return None, None

    @property
    def data(self) -> dict:
        """The episode's rollout data for `PPO.update`."""
        d = self.steps
        return {"x": jnp.stack(d["x"]), "u": jnp.stack(d["u"]), "logp": jnp.stack(d["logp"]),
                "value": np.asarray(jnp.stack(d["value"]), np.float64), "reward": np.asarray(d["reward"]),
                "bootstrap": self.bootstrap, "starts": _stack(d["starts"])}

    def end(self) -> dict:
        if not self.learn:
            return {}
        self.state, metrics = self.ppo.update(self.state, self.data)
        return metrics | {"skipped_updates": int(self.state.skipped)}


@dataclass(frozen=True)
class PPOLaps:
    """The PPO baseline in a lap-by-lap run (`rtrrl.train.lap_run.run_laps`): one rollout and one update per
    lap; the checkpoint after a lap holds the actor, the fresh critic and both optimisers."""

    config: PPOConfig
    stage: str = "ppo"

    def driver(self, spec, model, seed: int, buffers) -> PPOLearner:
        ppo = PPO(spec.policy.capped(self.config.sigma_max), self.config, frozen_encoder(model))
        k_critic, k_run = jax.random.split(jax.random.PRNGKey(seed))
        critic = build_network(spec.cell, spec.input_size, spec.hidden, 1, k_critic, spec.cell_options)
        state = ppo.init(k_run, model.actor, critic)
        return PPOLearner(ppo, state if buffers is None else Flattener.of(state).unpack(buffers))


def ppo_finetune(env, spec, model, config: PPOConfig, folder, **laps) -> list[dict]:
    """PPO lap by lap: `run_laps` with `PPOLaps(config)` (the arguments, run folder and resume of
    `rtrrl.train.lap_run.rtrrl_finetune`)."""
    return run_laps(env, spec, model, PPOLaps(config), folder, **laps)
