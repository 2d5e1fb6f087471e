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
from rtrrl.checkpoint import ModelSpec, save_model
from rtrrl.tasks import TASKS
from rtrrl.train.bc import BCConfig, train_bc


def add_model_arguments(parser: argparse.ArgumentParser):
    parser.add_argument("--cell", choices=sorted(CELLS), required=True)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--latent", type=int, default=32)
    parser.add_argument("--ctrnn-rule", choices=["rflo", "rtrl"], default="rflo")


def model_spec(args, obs_shape) -> ModelSpec:
    task = TASKS[args.task]
    options = {"rule": args.ctrnn_rule} if args.cell == "ctrnn" else {}
    return ModelSpec(args.cell, args.hidden, task.action_low, task.action_high, tuple(obs_shape), latent=args.latent,
                     cell_options=options, obs_max=task.obs_max)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sorted(TASKS), default="carracing")
    parser.add_argument("--demos", type=Path, required=True, help="folder of demonstrations")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint file to write")
    parser.add_argument("--history", type=Path, help="JSON file for the per-epoch losses")
    parser.add_argument("--seed", type=int, default=0)
    add_model_arguments(parser)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seq-len", type=int, default=32)
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--rec-weight", type=float, default=1.0, help="η_rec, weight of the reconstruction loss")
    parser.add_argument("--val-fraction", type=float, default=0.1)
    parser.add_argument("--action-margin", type=float, default=1e-3,
                        help="demonstrated actions are clipped this far inside the (−1, 1)-scaled box before the "
                             "likelihood; small margins let actions on the boundary (pedals at 0) dominate the fit")
    parser.add_argument("--keep-best", action=argparse.BooleanOptionalAction, default=False,
                        help="keep the epoch with the lowest validation loss instead of the last")
    args = parser.parse_args(argv)

    episodes = TASKS[args.task].load_demos(args.demos)
    spec = model_spec(args, episodes[0][0].shape[1:])
    config = BCConfig(epochs=args.epochs, lr=args.lr, seq_len=args.seq_len, batch_size=args.batch_size,
                      val_fraction=args.val_fraction, rec_weight=args.rec_weight,
                      action_margin=args.action_margin, keep_best=args.keep_best)
    key_model, key_train = jax.random.split(jax.random.PRNGKey(args.seed))
    bar = tqdm(total=config.epochs, desc=f"pretrain {args.cell} seed {args.seed}", unit="epoch")

    def on_epoch(epoch, row):
        bar.update(1)
        bar.set_postfix(train=f"{row['train_loss']:.3f}", val=f"{row.get('val_loss', float('nan')):.3f}")

    model, history = train_bc(spec.build(key_model), spec.policy, episodes, config,
                              key=key_train, on_epoch=on_epoch)
    bar.close()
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
