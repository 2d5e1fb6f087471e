"""Behaviour cloning, then RTRRL fine-tuning, on Pendulum-v1 with the velocity masked (a small, fast study).

    python experiments/pendulum.py --cell lru --seeds 0 1 2 3

Per seed: record 30 episodes of the timid swinger (rtrrl/envs/pendulum.py), clone it into a recurrent policy
(BC, 60 epochs), fine-tune that policy online with RTRRL (rewards × 0.1; the critic learns alone for the
first --delay-steps), and print the mean mode-action return on 20 fixed reset seeds before and after.
The RTRRL defaults here are the study's (Adam on both networks, always; γ 0.98, λ 0.9, α_A 1e-4, α_C 1e-3).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import jax
import numpy as np
from common import add_agent_arguments, agent_config

from rtrrl.agent import Agent
from rtrrl.envs.pendulum import TimidSwinger, demonstrations, masked_pendulum
from rtrrl.train.bc import BCConfig, BCModel, train_bc
from rtrrl.train.evaluate import evaluate
from rtrrl.train.online import run_online

EVAL_SEEDS = range(20)


def clone_and_fine_tune(args, seed: int) -> tuple[float, float, int]:
    """(mean eval return of the clone, of the fine-tuned policy, skipped updates)."""
    env = masked_pendulum()
    demos = demonstrations(env, TimidSwinger(seed=seed), seeds=range(1000, 1030))
    agent = Agent.create(2, env.action_space.low, env.action_space.high, cell=args.cell, hidden_size=args.hidden,
                         config=agent_config(args))
    key = jax.random.PRNGKey(seed)
    model, _ = train_bc(BCModel(agent.new_actor(key)), agent.policy, demos,
                        BCConfig(epochs=60, batch_size=8, seq_len=50), key=key)
    mean_return = lambda actor: float(np.mean([r["return"] for r in evaluate(env, actor, agent.policy, EVAL_SEEDS)]))
    before = mean_return(model.actor)
    state = agent.init(jax.random.PRNGKey(seed + 1), actor=model.actor)
    compiled = agent.compile(state)
    scaled = gym.wrappers.TransformReward(masked_pendulum(), lambda r: 0.1 * r)  # TD errors of order 1
    buffers, logs = run_online(scaled, compiled, compiled.pack(state), steps=args.steps, seed=400 + seed)
    skipped = int(round(sum(log["mean_skipped"] * log["steps"] for log in logs)))
    return before, mean_return(compiled.unpack(buffers).actor), skipped


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cell", choices=["ctrnn", "lru", "lrcssm"], default="lru")
    parser.add_argument("--hidden", type=int, default=32)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--steps", type=int, default=40_000, help="fine-tuning steps (200 per episode)")
    add_agent_arguments(parser)
    parser.set_defaults(gamma=0.98, lam=0.9, actor_lr=1e-4, critic_lr=1e-3, penalty=0.0, adam=True, delay_steps=10_000)
    args = parser.parse_args(argv)
    for seed in args.seeds:
        before, after, skipped = clone_and_fine_tune(args, seed)
        print(f"{args.cell} seed {seed}: cloned {before:.0f} -> fine-tuned {after:.0f} ({after - before:+.0f}), "
              f"{skipped} skipped updates", flush=True)


if __name__ == "__main__":
    main()
