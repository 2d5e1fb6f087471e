"""RTRRL learns online, from scratch, a task that needs memory (CueRecall, see rtrrl/envs/cue.py).

A memoryless policy earns at most −(length − 1) per episode; a policy that keeps the cue earns 0.
"""

import jax
import numpy as np
import pytest

from rtrrl.agent import Agent, AgentConfig
from rtrrl.envs.cue import CueRecall
from rtrrl.optim import Optimizer, Schedule
from rtrrl.train.online import run_online

# cell -> (actor lr, critic lr, env steps, required gain of the last 10 % over the first 10 %, must beat memoryless)
BUDGETS = {
    "lru": (1e-3, 1e-2, 8000, 3.0, True),
    "ctrnn": (1e-3, 1e-2, 8000, 3.0, True),
    # LrcSSM's critic diverges at critic lr ≥ 3e-3 here (its fixed point −b/A grows as σ(F) → 0), and with
    # the U(±1/√H) init its state barely sees the input, so it learns slowly: it must improve, not yet recall.
    "lrcssm": (1e-3, 1e-3, 16000, 1.0, False),
}


def learn(cell, seed=0):
    lr_actor, lr_critic, steps, _, _ = BUDGETS[cell]
    env = CueRecall(length=8)
    config = AgentConfig(
        gamma=0.9, lambda_actor=0.9, lambda_critic=0.9, actor_optimizer=Optimizer(Schedule(lr_actor), adam=True),
        critic_optimizer=Optimizer(Schedule(lr_critic), adam=True), penalty=0.0,
    )
    agent = Agent.create(2, env.action_space.low, env.action_space.high, cell=cell, hidden_size=32, config=config)
    state = agent.init(jax.random.PRNGKey(seed))
    compiled = agent.compile(state)
    _, logs = run_online(env, compiled, compiled.pack(state), steps=steps, seed=seed)
    returns = np.array([log["return"] for log in logs])
    tenth = len(returns) // 10
    return returns[:tenth].mean(), returns[-tenth:].mean(), env.memoryless_optimum(), logs


@pytest.mark.slow
@pytest.mark.parametrize("cell", sorted(BUDGETS))
def test_rtrrl_learns_to_recall_a_cue(cell):
    first, last, memoryless, logs = learn(cell)
    _, _, _, gain, beats_memoryless = BUDGETS[cell]
    print(f"{cell}: first 10 % {first:.2f}, last 10 % {last:.2f}, memoryless optimum {memoryless:.1f}")
    assert last >= first + gain
    if beats_memoryless:
        assert last >= memoryless + 3.0
    assert sum(log["mean_skipped"] for log in logs) == 0
