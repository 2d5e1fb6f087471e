"""Behaviour-cloning pretraining of CNN autoencoder + recurrent policy from demonstrations.

    python experiments/pretrain.py --demos data/carracing/demos --cell lru --seed 0 \
        --out checkpoints/pretrain/lru_0.eqx --history metrics/pretrain/lru_0.json
    python experiments/pretrain.py --task linetracking --demos data/linetracking/demos --cell lrcssm ...

CarRacing demonstrations are episode files (rtrrl/data/carracing_demos.py); LineTracking demonstrations are
MMDVS-LF session folders (rtrrl/data/mmdvs.py), so the real dataset can be used as it is. Defaults are
params.yaml's, as for `dvc repro` (--params FILE starts from another, --set KEY=VALUE sets any key).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.common import (
    RENDERER_FLAG,
    add_cores_flag,
    add_groups,
    command_parser,
    pin_unless_all_cores,
    run_command,
)
from rtrrl.cells import CELLS
from rtrrl.cli import Flag, params_from_args
from rtrrl.data.checked_npz import DemoFormatError
from rtrrl.stages import run_pretrain
from rtrrl.tasks import TASKS
from rtrrl.train.bc import DemosTooShort

MODEL_FLAGS = [
    Flag("--hidden", "model.hidden", "hidden units H"),
    Flag("--latent", "model.latent", "latent size of the frame autoencoder"),
    Flag("--ctrnn-rule", "model.ctrnn_rule", "the CT-RNN's online gradient"),
]
BC_FLAGS = [
    Flag("--epochs", "pretrain.epochs"),
    Flag("--lr", "pretrain.lr"),
    Flag("--seq-len", "pretrain.seq_len"),
    Flag("--batch-size", "pretrain.batch_size"),
    Flag("--rec-weight", "pretrain.rec_weight", "η_rec, weight of the reconstruction loss"),
    Flag("--val-fraction", "pretrain.val_fraction"),
    Flag("--shift", "pretrain.shift", "augmentation: training windows of frames move by up to ± this many pixels "
         "(0: off)"),
    Flag("--censor", "pretrain.censor", "action dimensions (e.g. brake; CarRacing: steer gas brake) whose "
         "demonstrated value at the environment's lower bound (a pedal at rest) is fitted as the event "
         "u ≤ atanh(low/m), a censored likelihood, instead of the point u = atanh(low/m); `--censor` alone: none"),
    Flag("--carry-state", "pretrain.carry_state", "windows start from the state the actor reaches along its recording "
         "(else from zero)"),
    Flag("--keep-best", "pretrain.keep_best", "keep the best scored epoch instead of the last (see --select-by)"),
    Flag("--select-by", "pretrain.select_by", "how --keep-best scores an epoch: the mode policy's mean return on the "
         "selection tracks 30001–30002 (CarRacing; LineTracking: 2 laps of the squircle layout), never the "
         "evaluation's, or the validation loss"),
    Flag("--select-from", "pretrain.select_from", "score from this epoch on (1-based) ..."),
    Flag("--select-every", "pretrain.select_every", "... every N epochs, and the last epoch"),
]
SELECT_FLAGS = [RENDERER_FLAG]  # of the CarRacing selection tracks


def add_pretrain_arguments(parser: argparse.ArgumentParser) -> list:
    """The model, behaviour-cloning and selection flags (also the clone study's); returns the params flags."""
    return add_groups(parser, {"model": MODEL_FLAGS, "behaviour cloning": BC_FLAGS, "selection": SELECT_FLAGS})


def build_parser():
    parser = command_parser(__doc__)
    parser.add_argument("--demos", type=Path, required=True, help="folder of demonstrations")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint file to write")
    parser.add_argument("--history", type=Path, help="JSON file for the per-epoch losses")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cell", choices=sorted(CELLS), required=True)
    add_cores_flag(parser)
    return parser, add_pretrain_arguments(parser)


def parse_args(argv=None):
    """The arguments, with `params`: params.yaml (or --params) with the flags' keys set."""
    parser, flags = build_parser()
    args = parser.parse_args(argv)
    args.params = params_from_args(parser, args, flags, TASKS[args.task])
    return args


def main(argv=None):
    args = parse_args(argv)
    pin_unless_all_cores(args)
    parser = build_parser()[0]
    try:
        result = run_pretrain(args.params, TASKS[args.task], args.cell, args.seed, demos=args.demos, out=args.out,
                              history=args.history)
    except DemoFormatError as err:  # one line naming the file and field, exit code 1, no traceback
        parser.exit(1, f"{parser.prog}: {err}\n")
    except DemosTooShort as err:
        parser.exit(1, f"{parser.prog}: {args.demos}: {err}\n")
    history = result["history"]
    kept = next((row for row in history if row.get("best")), history[-1])
    print(f"wrote {args.out} (epoch {kept['epoch']}, val loss {kept.get('val_loss', float('nan')):.4f})")


if __name__ == "__main__":
    run_command(main)
