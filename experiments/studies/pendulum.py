"""Behaviour cloning, then RTRRL fine-tuning, on Pendulum-v1 with the velocity masked (a small, fast study).

    python experiments/studies/pendulum.py --cell lru --seeds 0 1 2

Per seed: record 30 episodes of the timid swinger (rtrrl/envs/masked_pendulum.py), clone it into a recurrent policy
(BC, 60 epochs), fine-tune that policy online with RTRRL (rewards × 0.1), and print the mean mode-action
return on 20 fixed reset seeds before and after (rtrrl/train/pendulum_study.py). The RTRRL flags start from the
study's recipe (`study_recipe`), not params.yaml's: Adam on both networks, γ 0.98, λ 0.9, α_C 1e-3, α_A 0 for
the first --delay-steps, then decaying linearly from 1e-4 to 1e-5 by the last step.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from experiments.common import FINETUNE_FLAGS
from rtrrl.cells import CELLS
from rtrrl.cli import add_flags, add_params_arguments, params_from_args
from rtrrl.config import Params
from rtrrl.tasks import DEFAULT_TASK, TASKS
from rtrrl.train.pendulum_study import PendulumStudy, clone_and_fine_tune, study_recipe


def parse_args(argv=None) -> argparse.Namespace:
    """The arguments, with `config`: the study's AgentConfig (the recipe for --steps, then the RTRRL flags)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cell", choices=sorted(CELLS), default="lru")
    parser.add_argument("--hidden", type=int, default=PendulumStudy.hidden)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--steps", type=int, default=PendulumStudy.steps, help="fine-tuning steps (200 per episode)")
    add_params_arguments(parser)
    add_flags(parser.add_argument_group("RTRRL (flag defaults shown: params.yaml's; here the recipe's)"),
              FINETUNE_FLAGS)
    args = parser.parse_args(argv)
    delay = study_recipe().delay_steps if args.flag_delay_steps is None else args.flag_delay_steps
    start = replace(Params(), finetune=study_recipe(args.steps, delay))  # the decay ends at the last step
    args.params = params_from_args(parser, args, FINETUNE_FLAGS, TASKS[DEFAULT_TASK], start=start)
    args.config = args.params.finetune.agent_config()
    return args


def main(argv=None):
    args = parse_args(argv)
    study = PendulumStudy(cell=args.cell, hidden=args.hidden, steps=args.steps)
    for seed in args.seeds:
        result = clone_and_fine_tune(study, args.config, seed)
        print(f"{args.cell} seed {seed}: cloned {result.cloned:.0f} -> fine-tuned {result.fine_tuned:.0f} "
              f"({result.gain:+.0f}), {result.skipped} skipped updates", flush=True)


if __name__ == "__main__":
    main()
