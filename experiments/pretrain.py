"""Behaviour-cloning pretraining of CNN autoencoder + recurrent policy from demonstrations.

    python experiments/pretrain.py --demos data/carracing/demos --cell lru --seed 0 \
        --out checkpoints/pretrain/lru_0.eqx --history metrics/pretrain/lru_0.json
    python experiments/pretrain.py --task linetracking --demos data/linetracking/demos --cell lrcssm ...

CarRacing demonstrations are episode files (rtrrl/data/carracing_demos.py); LineTracking demonstrations are
MMDVS-LF session folders (rtrrl/data/mmdvs.py), so the real dataset can be used as it is.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
from tqdm import tqdm

from rtrrl.cells import CELLS
from rtrrl.checkpoint import save_model
from rtrrl.model import ModelSpec
from rtrrl.data.checked_npz import DemoFormatError
from rtrrl.tasks import TASKS
from rtrrl.envs.carracing import SELECT_SEEDS, add_renderer_argument, make_carracing
from rtrrl.envs.line_tracking import LineTrackingConfig, make_linetracking
from rtrrl.train.bc import BCConfig, DemosTooShort, train_bc
from rtrrl.train.evaluate import closed_loop_score


def add_model_arguments(parser: argparse.ArgumentParser):
    """The architecture, except the cell."""
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--latent", type=int, default=32)
    parser.add_argument("--ctrnn-rule", choices=["rflo", "rtrl"], default="rflo")


SELECT_LAYOUT = "squircle"  # LineTracking's closed-loop model selection (evaluation and fine-tuning: oval)


def add_bc_arguments(parser: argparse.ArgumentParser):
    g = parser.add_argument_group("behaviour cloning")
    g.add_argument("--epochs", type=int, default=20)
    g.add_argument("--lr", type=float, default=1e-3)
    g.add_argument("--seq-len", type=int, default=32)
    g.add_argument("--batch-size", type=int, default=2)
    g.add_argument("--rec-weight", type=float, default=1.0, help="η_rec, weight of the reconstruction loss")
    g.add_argument("--val-fraction", type=float, default=0.1)
    g.add_argument("--action-margin", type=float, default=1e-3,
                   help="demonstrated a/m are clipped this far inside (−1, 1) before atanh (full steering lock)")
    g.add_argument("--shift", type=int, default=4,
                   help="augmentation: training windows of frames move by up to ± this many pixels (0: off)")
    g.add_argument("--censor", nargs="*", default=["brake"], metavar="DIM",
                   help="action dimensions (e.g. brake; CarRacing: steer gas brake) whose demonstrated value at the "
                        "environment's lower bound (a pedal at rest) is fitted as the event u ≤ atanh(low/m), a "
                        "censored likelihood, instead of the point u = atanh(low/m); `--censor` alone: none")
    g.add_argument("--carry-state", action=argparse.BooleanOptionalAction, default=True,
                   help="windows start from the state reached along the recording (else from zero)")
    g.add_argument("--keep-best", action=argparse.BooleanOptionalAction, default=True,
                   help="keep the best scored epoch instead of the last (see --select-by)")
    g.add_argument("--select-by", choices=["driving", "val_loss"], default="driving",
                   help="with --keep-best: the mode policy's mean return on --select-tracks (CarRacing; "
                        "LineTracking: --select-laps laps), or the validation loss")
    g.add_argument("--select-tracks", type=int, nargs="+", default=list(SELECT_SEEDS),
                   help="CarRacing track seeds for the closed-loop selection (not the evaluation tracks)")
    add_renderer_argument(g)  # of the CarRacing selection tracks
    g.add_argument("--select-laps", type=int, default=2,
                   help=f"LineTracking: laps on the {SELECT_LAYOUT!r} layout (not the evaluation's) for the selection")
    g.add_argument("--select-from", type=int, default=4, help="score from this epoch on (1-based) ...")
    g.add_argument("--select-every", type=int, default=2, help="... every N epochs, and the last epoch")


def bc_config(args) -> BCConfig:
    return BCConfig(epochs=args.epochs, lr=args.lr, seq_len=args.seq_len, batch_size=args.batch_size,
                    val_fraction=args.val_fraction, rec_weight=args.rec_weight,
                    action_margin=args.action_margin, keep_best=args.keep_best, select_from=args.select_from,
                    select_every=args.select_every, shift=args.shift, carry_state=args.carry_state,
                    censor_low=TASKS[args.task].censor_low(args.censor))


def check_censor(parser: argparse.ArgumentParser, task: str, names: list[str]):
    """A usage error naming --censor for an action dimension that `task` does not have."""
    try:
        TASKS[task].censor_low(names)
    except ValueError as err:
        parser.error(f"--censor: {err}")


def selection_score(args, spec: ModelSpec):
    """The closed-loop score of `--keep-best --select-by driving` (None otherwise), and the env to close after."""
    if not (args.keep_best and args.select_by == "driving"):
        return None, None
    if args.task == "carracing":
        env, seeds = make_carracing(renderer=args.renderer), args.select_tracks
    else:
        env = make_linetracking(LineTrackingConfig(layout=SELECT_LAYOUT))
        seeds = [0] + [None] * (args.select_laps - 1)
    return closed_loop_score(env, spec.policy, seeds), env


def model_spec(args, obs_shape) -> ModelSpec:
    task = TASKS[args.task]
    options = {"rule": args.ctrnn_rule} if args.cell == "ctrnn" else {}
    return ModelSpec(args.cell, args.hidden, task.action_scale, tuple(obs_shape), latent=args.latent,
                     cell_options=options, obs_max=task.obs_max)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sorted(TASKS), default="carracing")
    parser.add_argument("--demos", type=Path, required=True, help="folder of demonstrations")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint file to write")
    parser.add_argument("--history", type=Path, help="JSON file for the per-epoch losses")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cell", choices=sorted(CELLS), required=True)
    add_model_arguments(parser)
    add_bc_arguments(parser)
    args = parser.parse_args(argv)
    check_censor(parser, args.task, args.censor)

    try:
        episodes = TASKS[args.task].load_demos(args.demos)
    except DemoFormatError as err:  # one line naming the file and field, exit code 1, no traceback
        parser.exit(1, f"{parser.prog}: {err}\n")
    spec = model_spec(args, episodes[0][0].shape[1:])
    config = bc_config(args)
    key_model, key_train = jax.random.split(jax.random.PRNGKey(args.seed))
    bar = tqdm(total=config.epochs, desc=f"pretrain {args.cell} seed {args.seed}", unit="epoch")

    def on_epoch(epoch, row):
        bar.update(1)
        bar.set_postfix(train=f"{row['train_loss']:.3f}", val=f"{row.get('val_loss', float('nan')):.3f}")

    score, env = selection_score(args, spec)
    try:
        model, history = train_bc(spec.build(key_model), spec.policy, episodes, config,
                                  key=key_train, on_epoch=on_epoch, score=score)
    except DemosTooShort as err:
        bar.leave = False  # `finally` closes the bar without leaving its line ...
        bar.clear()  # ... and the error, printed now, is the only line left
        parser.exit(1, f"{parser.prog}: {args.demos}: {err}\n")
    finally:
        bar.close()
        if env is not None:
            env.close()
    meta = {"stage": "pretrain", "seed": args.seed, "demos": str(args.demos), "history": history,
            "bc": config.__dict__}
    save_model(args.out, spec, model, meta)
    if args.history:
        args.history.parent.mkdir(parents=True, exist_ok=True)
        args.history.write_text(json.dumps(history, indent=1))
    kept = next((row for row in history if row.get("best")), history[-1])
    print(f"wrote {args.out} (epoch {kept['epoch']}, val loss {kept.get('val_loss', float('nan')):.4f})")


if __name__ == "__main__":
    main()
