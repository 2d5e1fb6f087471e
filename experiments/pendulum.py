"""Behaviour cloning, then RTRRL fine-tuning, on Pendulum-v1 with the velocity masked (a small, fast study).

    python experiments/pendulum.py --cell lru --seeds 0 1 2

Per seed: record 30 episodes of the timid swinger (rtrrl/envs/pendulum.py), clone it into a recurrent policy
(BC, 60 epochs), fine-tune that policy online with RTRRL (rewards × 0.1), and print the mean mode-action
return on 20 fixed reset seeds before and after (rtrrl/train/pendulum.py). The RTRRL defaults here are the
study's recipe (`study_agent_config`): Adam on both networks, γ 0.98, λ 0.9, α_C 1e-3, α_A 0 for the first
--delay-steps, then decaying linearly from 1e-4 to 1e-5 by the last step.
"""

from __future__ import annotations

import argparse

from common import add_agent_arguments, agent_config

from rtrrl.cells import CELLS
from rtrrl.train.pendulum import PendulumStudy, clone_and_fine_tune, study_agent_config


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cell", choices=sorted(CELLS), default="lru")
    parser.add_argument("--hidden", type=int, default=32)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--steps", type=int, default=40_000, help="fine-tuning steps (200 per episode)")
    add_agent_arguments(parser)
    recipe = study_agent_config()
    parser.set_defaults(
        gamma=recipe.gamma, lam=recipe.lambda_actor, actor_lr=recipe.actor_lr.lr, critic_lr=recipe.critic_lr.lr,
        penalty=recipe.penalty, adam=recipe.adam, delay_steps=recipe.actor_lr.delay_steps,
        decay=recipe.actor_lr.decay, decay_steps=None,
    )
    args = parser.parse_args(argv)
    if args.decay_steps is None:  # the decay ends at the last step
        args.decay_steps = max(args.steps - args.delay_steps, 1)
    return args


def main(argv=None):
    args = parse_args(argv)
    study = PendulumStudy(cell=args.cell, hidden=args.hidden, steps=args.steps)
    for seed in args.seeds:
        result = clone_and_fine_tune(study, agent_config(args), seed)
        print(f"{args.cell} seed {seed}: cloned {result.cloned:.0f} -> fine-tuned {result.fine_tuned:.0f} "
              f"({result.gain:+.0f}), {result.skipped} skipped updates", flush=True)


if __name__ == "__main__":
    main()
