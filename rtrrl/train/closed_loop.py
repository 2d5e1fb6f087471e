"""Closed-loop evaluation without learning, one episode per seed: the policy's mode (the paper's evaluation)
or its samples (what on-policy fine-tuning executes)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import numpy as np

from rtrrl.networks import RecurrentNet
from rtrrl.policy import Categorical, TanhGaussian
from rtrrl.train.online import run_episodes


@eqx.filter_jit
def act(actor: RecurrentNet, encode: Callable | None, policy: TanhGaussian | Categorical, sampled: bool, state, obs,
        reset, key):
    """One step: (state, action, the family's diagnostics, next key), the action the mode (m ⊙ tanh(μ)) or a sample
    (m ⊙ tanh(u), u ~ N(μ, σ)); for a categorical policy the argmax or a sampled index, and its diagnostics the
    action probabilities instead of σ. Module-level, so that evaluating another model of the same architecture
    (e.g. every epoch of behaviour cloning) compiles nothing new; `encode` is a model's bound method (a PyTree) or
    None."""
    state, z = actor.step(state, obs if encode is None else encode(obs), reset)
    sigma = policy.diagnostics(z)
    key, k = jax.random.split(key)
    action = policy.squash(policy.sample(k, z)) if sampled else policy.mode(z)
    return state, action, sigma, key


class PolicyDriver:
    """A policy without learning as a `Driver`: the mode action, or sampled actions (from `key` on)."""

    metric_names, gamma = (), 1.0

    def __init__(self, actor: RecurrentNet, policy: TanhGaussian | Categorical, encode: Callable | None,
                 key: jax.Array | None):
        self.actor, self.policy, self.encode = actor, policy, encode
        self.sampled, self.key = key is not None, jax.random.PRNGKey(0) if key is None else key
        self.sigmas = []

    def _act(self, obs, reset: bool):
        self.state, action, sigma, self.key = act(self.actor, self.encode, self.policy, self.sampled, self.state,
                                                  np.asarray(obs, np.float32), reset, self.key)
        self.sigmas.append(sigma)
        return action

    def begin(self, obs):
        self.state, self.sigmas = self.actor.cell.init_state(), []
        return self._act(obs, True)

    def step(self, obs, reward, terminated, truncated, obs_start):
        return (None if terminated or truncated else self._act(obs, False)), None

    def end(self) -> dict:
        return {"sigma": np.mean(np.asarray(self.sigmas), axis=0).tolist()}


def evaluate(
    env,
    actor: RecurrentNet,
    policy: TanhGaussian | Categorical,
    seeds: Sequence[int | None],
    *,
    encode: Callable | None = None,
    record: Callable[[object, dict], dict] | None = None,
    sample_key: jax.Array | None = None,
) -> list[dict]:
    """Per seed: {"seed", "return", "steps", "info": summed numeric info, "trace": [record(env, info) per step],
    "sigma": mean σ per action dimension (a categorical policy: its mean action probabilities)}. With `sample_key`
    the actions are sampled, else the mode.

    A seed of None continues the environment where the last episode ended (LineTracking's next lap).
    """
    seeds, results = list(seeds), []

    def done(i, summary, log):
        results.append({"seed": seeds[i], "return": log.ret, "steps": log.steps, "info": log.info_sums,
                        "trace": log.trace, "sigma": summary["sigma"]})

    reset_seed = lambda i: None if seeds[i] is None else int(seeds[i])
    run_episodes(env, PolicyDriver(actor, policy, encode, sample_key), reset_seed, episodes=len(seeds),
                 reset_after_last=False, summed_info=None, record=record, on_episode=done)
    return results


def closed_loop_score(env, policy: TanhGaussian, seeds: Sequence[int | None]) -> Callable:
    """score(model) = mean return of the model's mode policy over one episode per seed (validation tracks,
    never the evaluation ones): behaviour cloning's model selection on what matters, driving."""

    def score(model) -> float:
        return float(np.mean([r["return"] for r in evaluate(env, model.actor, policy, seeds, encode=model.encode)]))

    return score
