"""A small, fast fine-tuning study: clone the timid swinger on masked Pendulum-v1, then fine-tune with RTRRL.

Per seed: record `demo_episodes` episodes of `TimidSwinger` (rtrrl/envs/masked_pendulum.py), clone them into a
recurrent policy by behaviour cloning, fine-tune that policy online for `steps` environment steps
(rewards × `reward_scale`, so TD errors are of order 1), and score the clone and the fine-tuned policy by
their mean mode-action return on the fixed reset seeds 0 … `eval_episodes` − 1 (the demonstrations use
seeds 1000 +, the fine-tuning its own sequence from 400 + seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import jax
import numpy as np

from rtrrl.agent import Agent, AgentConfig
from rtrrl.config import FinetuneConfig
from rtrrl.envs.masked_pendulum import TimidSwinger, demonstrations, masked_pendulum
from rtrrl.model import BCModel
from rtrrl.train.bc import BCConfig, train_bc
from rtrrl.train.closed_loop import evaluate
from rtrrl.train.online import run_online


@dataclass(frozen=True)
class PendulumStudy:
    cell: str = "lru"
    hidden: int = 32
    demo_episodes: int = 30
    bc_epochs: int = 60
    steps: int = 40_000
    reward_scale: float = 0.1
    eval_episodes: int = 20


def study_recipe(steps: int = 40_000, delay_steps: int = 10_000) -> FinetuneConfig:
    """The study's RTRRL recipe: Adam on both networks, γ 0.98, λ 0.9, α_C 1e-3; the actor waits
    `delay_steps` (the fresh critic learns first), then α_A decays linearly from 1e-4 to 1e-5 by `steps`.

    The decay matters: with a constant α_A the last updates' noise decides the outcome (8 seeds:
    −34 … +190, two worse), with the decay all 8 seeds improve (+23 … +184).
    """
    return FinetuneConfig(gamma=0.98, lam=0.9, penalty=0.0, adam=True, critic_lr=1e-3, actor_lr=1e-4,
                          decay="linear", decay_steps=max(steps - delay_steps, 1), delay_steps=delay_steps)


def study_agent_config(steps: int = 40_000, delay_steps: int = 10_000) -> AgentConfig:
    """`study_recipe` as the agent's configuration."""
    return study_recipe(steps, delay_steps).agent_config()


@dataclass(frozen=True)
class StudyResult:
    cloned: float  # mean evaluation return of the cloned policy
    fine_tuned: float  # … and of the fine-tuned one
    skipped: int  # updates the agent's non-finite guard skipped

    @property
    def gain(self) -> float:
        return self.fine_tuned - self.cloned


def clone_and_fine_tune(study: PendulumStudy, config: AgentConfig, seed: int) -> StudyResult:
    env = masked_pendulum()
    demos = demonstrations(env, TimidSwinger(seed=seed), seeds=range(1000, 1000 + study.demo_episodes))
    agent = Agent.create(2, env.action_space.low, env.action_space.high, cell=study.cell,
                         hidden_size=study.hidden, config=config)
    key = jax.random.PRNGKey(seed)
    model, _ = train_bc(BCModel(agent.new_actor(key)), agent.policy, demos,
                        BCConfig(epochs=study.bc_epochs, batch_size=8, seq_len=50), key=key)

    def mean_return(actor) -> float:
        return float(np.mean([r["return"] for r in evaluate(env, actor, agent.policy, range(study.eval_episodes))]))

    cloned = mean_return(model.actor)
    state = agent.init(jax.random.PRNGKey(seed + 1), actor=model.actor)
    compiled = agent.compile(state)
    scaled = gym.wrappers.TransformReward(masked_pendulum(), lambda r: study.reward_scale * r)
    buffers, logs = run_online(scaled, compiled, compiled.pack(state), steps=study.steps, seed=400 + seed)
    skipped = int(round(sum(log["mean_skipped"] * log["steps"] for log in logs)))
    return StudyResult(cloned, mean_return(compiled.unpack(buffers).actor), skipped)
