"""RTRRL fine-tuning improves a recurrent policy cloned from a weak controller (Pendulum-v1, velocity masked).

Behaviour cloning of the timid swinger (rtrrl/envs/pendulum.py), then RTRRL on the same task: the critic
learns alone for the first DELAY steps (actor lr 0), then both learn. Evaluation is the mode action on 20
fixed reset seeds, before and after (the swinger itself scores ≈ −1300 there). This is the CI budget
(40k steps); the numbers at other budgets and seeds are in the issue notes.
"""

import gymnasium as gym
import jax
import numpy as np
import pytest

from rtrrl.agent import Agent, AgentConfig
from rtrrl.envs.pendulum import TimidSwinger, demonstrations, masked_pendulum
from rtrrl.optim import Schedule
from rtrrl.train.bc import BCConfig, BCModel, train_bc
from rtrrl.train.evaluate import evaluate
from rtrrl.train.online import run_online

EVAL_SEEDS = list(range(20))
DELAY, STEPS = 10_000, 40_000


def mean_return(env, actor, policy):
    return float(np.mean([r["return"] for r in evaluate(env, actor, policy, EVAL_SEEDS)]))


def clone_and_fine_tune(seed=0, cell="lru", delay=DELAY, steps=STEPS):
    """(mean eval return of the clone, of the fine-tuned policy, per-episode fine-tuning logs)."""
    env = masked_pendulum()
    demos = demonstrations(env, TimidSwinger(seed=seed), seeds=range(1000, 1030))
    config = AgentConfig(
        gamma=0.98, lambda_actor=0.9, lambda_critic=0.9, actor_lr=Schedule(1e-4, delay_steps=delay),
        critic_lr=Schedule(1e-3), penalty=0.0, adam=True,
    )
    agent = Agent.create(2, env.action_space.low, env.action_space.high, cell=cell, hidden_size=32, config=config)
    key = jax.random.PRNGKey(seed)
    model, _ = train_bc(BCModel(agent.new_actor(key)), agent.policy, demos,
                        BCConfig(epochs=60, batch_size=8, seq_len=50), key=key)
    before = mean_return(env, model.actor, agent.policy)

    state = agent.init(jax.random.PRNGKey(seed + 1), actor=model.actor)
    compiled = agent.compile(state)
    scaled = gym.wrappers.TransformReward(masked_pendulum(), lambda r: 0.1 * r)  # TD errors of order 1
    buffers, logs = run_online(scaled, compiled, compiled.pack(state), steps=steps, seed=400 + seed)
    after = mean_return(env, compiled.unpack(buffers).actor, agent.policy)
    return before, after, logs


@pytest.mark.slow
def test_rtrrl_fine_tuning_improves_a_policy_cloned_from_a_weak_controller():
    before, after, logs = clone_and_fine_tune()
    print(f"cloned {before:.0f}, fine-tuned {after:.0f} (mean return of {len(EVAL_SEEDS)} episodes)")
    assert sum(log["mean_skipped"] for log in logs) == 0
    assert after >= before + 75.0

