"""The fast runner for jittable vector-observation tasks: RTRRL as one jitted `lax.scan` over environment and
agent (docs/design.md § The agent step), instead of the host loop's one dispatch per step (`rtrrl.train.online`).

Per step, inside the scan: the environment steps with the current action; at an episode end it resets from
the next key of its reset chain (`rtrrl.envs.functional.next_reset_key`); the agent makes its one update and
picks the next action (`Agent.step`, the same function the host loop jits). From the same seed the scan and
`run_online` on a `GymAdapter` of the same environment take the same steps (tests/test_jitted_runner.py).

`evaluate` is the RTRRL paper's evaluation: `envs` copies of the environment, each run for `steps` steps with
*sampled* actions of the current actor and no learning; its score is the mean over the copies of the first
episode's return (the paper's code: the return up to each copy's first episode end, or all `steps` rewards
where none ended). `train` alternates `eval_every` learning steps with an evaluation, keeps the best score,
stops after `patience` evaluations without a better one (the paper's early stopping) or once the best reaches
`target` (a task's maximum return: it cannot improve), and can resume from a checkpoint of its carry.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rtrrl.agent import STEP_METRICS, Agent, AgentState
from rtrrl.envs.functional import FunctionalEnv, next_reset_key, reset_chain
from rtrrl.flat import Buffers, Flattener
from rtrrl.networks import RecurrentNet

PyTree = Any


class Carry(NamedTuple):
    """Everything a run carries from one step to the next."""

    agent: AgentState
    env: PyTree
    action: jax.Array
    key: jax.Array  # the environment's reset chain
    ret: jax.Array  # the running episode's return
    length: jax.Array  # int32: its steps so far


class StepLog(NamedTuple):
    reward: jax.Array
    done: jax.Array
    episode_return: jax.Array  # the return of the episode that ended at this step (0 elsewhere)
    episode_length: jax.Array
    metrics: jax.Array  # the agent's (`Agent.metric_names`)


def _where(pred, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


def start(agent: Agent, env: FunctionalEnv, state: AgentState, seed: int) -> Carry:
    """The first episode's reset from `reset_chain(seed)` and the agent's first action."""
    key, k = next_reset_key(reset_chain(seed))
    env_state, obs = env.reset(k)
    state, action = agent.begin(state, obs.astype(jnp.float32))
    return Carry(state, env_state, action, key, jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32))


def transition(agent: Agent, env: FunctionalEnv, c: Carry) -> tuple[Carry, StepLog]:
    """One environment step and the agent's update on it (a restart at the next episode's first observation)."""
    env_state, obs, reward, terminated, truncated = env.step(c.env, c.action)
    done = jnp.logical_or(terminated, truncated)
    key_next, k = next_reset_key(c.key)
    reset_state, obs_start = env.reset(k)
    x_next = obs.astype(jnp.float32)
    x_start = jnp.where(done, obs_start.astype(jnp.float32), x_next)  # as `CompiledAgent.step`
    s, action, metrics = agent.step(c.agent, x_next, reward.astype(jnp.float32), terminated, truncated, x_start)
    ret, length = c.ret + reward, c.length + 1
    log = StepLog(reward, done, jnp.where(done, ret, 0.0), jnp.where(done, length, 0), metrics)
    zero = jnp.zeros_like
    carry = Carry(s, _where(done, reset_state, env_state), action, jnp.where(done, key_next, c.key),
                  jnp.where(done, zero(ret), ret), jnp.where(done, zero(length), length))
    return carry, log


def advance(agent: Agent, env: FunctionalEnv, carry: Carry, steps: int) -> tuple[Carry, StepLog]:
    """`steps` transitions in one `lax.scan` (jit it with `steps` static: `Runner`)."""
    return jax.lax.scan(lambda c, _: transition(agent, env, c), carry, None, length=steps)


class Evaluation(NamedTuple):
    score: jax.Array  # mean over the copies of the first episode's return (the paper's)
    mean_return: jax.Array  # mean return of every episode that ended within `steps`
    episodes: jax.Array  # how many ended


def evaluate(policy, actor: RecurrentNet, env: FunctionalEnv, key: jax.Array, envs: int = 10,
             steps: int = 1000) -> Evaluation:
    """Sampled actions of `actor` in `envs` copies of `env` for `steps` steps each, no learning (module docstring)."""

    def one(key):
        key_env, key_act = jax.random.split(key)
        key_env, k = next_reset_key(key_env)
        env_state, obs = env.reset(k)
        zero = jnp.zeros((), jnp.float32)
        init = (env_state, obs, actor.cell.init_state(), jnp.array(True), key_env, key_act, zero, zero, zero,
                jnp.array(False), zero)

        def body(c, _):
            env_state, obs, h, first, key_env, key_act, ret, first_ret, total, seen, count = c
            h, z = actor.step(h, obs.astype(jnp.float32), first)
            key_act, k = jax.random.split(key_act)
            env_state, obs, reward, terminated, truncated = env.step(env_state, policy.squash(policy.sample(k, z)))
            done = jnp.logical_or(terminated, truncated)
            ret = ret + reward
            first_ret = jnp.where(jnp.logical_and(done, ~seen), ret, first_ret)
            seen = jnp.logical_or(seen, done)
            total, count = total + jnp.where(done, ret, 0.0), count + done
            key_next, k = next_reset_key(key_env)
            reset_state, obs_start = env.reset(k)
            env_state, obs = _where(done, (reset_state, obs_start), (env_state, obs))
            key_env = jnp.where(done, key_next, key_env)
            return (env_state, obs, h, done, key_env, key_act, jnp.where(done, 0.0, ret), first_ret, total, seen,
                    count), None

        c, _ = jax.lax.scan(body, init, None, length=steps)
        ret, first_ret, total, seen, count = c[6], c[7], c[8], c[9], c[10]
        return jnp.where(seen, first_ret, ret), total, count

    first, total, count = jax.vmap(one)(jax.random.split(key, envs))
    episodes = jnp.sum(count)
    return Evaluation(jnp.mean(first), jnp.sum(total) / jnp.maximum(episodes, 1.0), episodes)


@dataclass(frozen=True, eq=False)
class Runner:
    """The jitted pieces of a run of `agent` on `env`: `start`, `advance` (`chunk` steps per call), `evaluate`."""

    agent: Agent
    env: FunctionalEnv
    chunk: int
    eval_envs: int = 10
    eval_steps: int = 1000

    def __post_init__(self):
        agent, env = self.agent, self.env
        object.__setattr__(self, "start", jax.jit(lambda s, seed: start(agent, env, s, seed), static_argnums=1))
        object.__setattr__(self, "advance", jax.jit(lambda c: advance(agent, env, c, self.chunk)))
        object.__setattr__(self, "evaluate", jax.jit(
            lambda actor, key: evaluate(agent.policy, actor, env, key, self.eval_envs, self.eval_steps)))


@dataclass
class History:
    """What `train` measured: per evaluation its step count, score, mean return and episodes; per learning chunk
    the training episodes' mean return, their number and the skipped updates; the best score and when."""

    evals: list[dict] = field(default_factory=list)
    chunks: list[dict] = field(default_factory=list)
    best: float = -np.inf
    best_steps: int = 0
    steps: int = 0
    since_best: int = 0
    seconds: float = 0.0
    compile_seconds: float = 0.0
    stopped: str = ""

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> History:
        return cls(**data)


def _chunk_summary(log: StepLog) -> dict:
    done = np.asarray(log.done)
    returns = np.asarray(log.episode_return)[done]
    metrics = np.asarray(log.metrics)
    column = lambda name: metrics[:, STEP_METRICS.index(name)]
    return {"episodes": int(done.sum()), "mean_return": float(returns.mean()) if len(returns) else None,
            "skipped": int(column("skipped").sum()), "mean_abs_td_error": float(np.abs(column("td_error")).mean()),
            "mean_value": float(column("value").mean()), "mean_entropy": float(column("entropy").mean())}


def train(runner: Runner, state: AgentState, seed: int, *, steps: int, eval_every: int | None = None,
          patience: int | None = None, target: float | None = None, checkpoint: Path | None = None,
          on_eval: Callable[[History], None] | None = None) -> tuple[AgentState, History]:
    """Learn for at most `steps` environment steps from `state`, summarising every `runner.chunk` steps and
    evaluating every `eval_every` (default: every chunk; module docstring); returns the final agent state and the
    `History`. With `checkpoint` (an .npz path) the carry and the history are saved after every evaluation and a
    rerun resumes from them, taking the same steps."""
    eval_every = eval_every or runner.chunk
    if eval_every % runner.chunk or steps % eval_every:
        raise ValueError(f"need steps ({steps}) a multiple of eval_every ({eval_every}), a multiple of the chunk "
                         f"({runner.chunk})")
    eval_key = jax.random.fold_in(jax.random.PRNGKey(seed), 0x5EED)
    carry = runner.start(state, seed)
    flat = Flattener.of(carry)
    history = History()
    if checkpoint is not None and Path(checkpoint).exists():
        saved = np.load(checkpoint)
        carry = flat.unpack(Buffers(jnp.asarray(saved["real"]), jnp.asarray(saved["bits"])))
        history = History.from_json(json.loads(str(saved["history"])))
    t0 = time.perf_counter()
    advance = runner.advance.lower(carry).compile()
    evaluate = runner.evaluate.lower(carry.agent.actor, eval_key).compile()
    history.compile_seconds += time.perf_counter() - t0
    while history.steps < steps and not history.stopped:
        t1 = time.perf_counter()
        carry, log = advance(carry)
        history.steps += runner.chunk
        history.chunks.append({"steps": history.steps, **_chunk_summary(log)})
        if history.steps % eval_every == 0:
            evaluation = evaluate(carry.agent.actor, jax.random.fold_in(eval_key, history.steps))
            score = float(evaluation.score)
            history.evals.append({"steps": history.steps, "score": score,
                                  "mean_return": float(evaluation.mean_return), "episodes": int(evaluation.episodes)})
            if score > history.best:
                history.best, history.best_steps, history.since_best = score, history.steps, 0
            else:
                history.since_best += 1
            if target is not None and history.best >= target:
                history.stopped = "target"
            elif patience is not None and history.since_best >= patience:
                history.stopped = "patience"
        history.seconds += time.perf_counter() - t1
        if history.steps % eval_every == 0:
            if checkpoint is not None:
                _save(Path(checkpoint), flat.pack(carry), history)
            if on_eval is not None:
                on_eval(history)
    if not history.stopped:
        history.stopped = "steps"
    return carry.agent, history


def _save(path: Path, buffers, history: History) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, real=np.asarray(buffers.real), bits=np.asarray(buffers.bits),
             history=np.array(json.dumps(history.to_json())))
    tmp.replace(path)
