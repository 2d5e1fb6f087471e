"""Do noise draws of one recipe agree? Fine-tune each clone D times from the same start with other action noise
(noise seed s + 100·d, the draws of experiments/studies/replicate.py and `finetune_study.py --noise-seed-offset`),
then compare what the draws did to the weights and to the evaluation (the mode on the evaluation tracks):

- each draw's paired change (after − before per episode: the same clone on the same track);
- the cosines between the draws' weight changes Δ_d = θ_d − θ_pre (≈ 0: the draws move the weights in unrelated
  directions; ≈ 1: the recipe has a direction of its own);
- the clone moved by what the draws share, θ_pre + mean_d Δ_d ("mean"), and the same direction at the draws'
  mean distance ‖Δ_d‖ ("mean, rescaled"): if these gain where single draws scatter, the recipe's direction is
  good and a single run's noise is what hides it.

    python experiments/studies/noise_draws.py --cell lrcssm --seeds 2 3 4 --draws 4 --profile capped_shaped \\
        --checkpoints experiments/studies/archive/2026-12-22_bayes-paper-like-clones-seeds234-rebuilt/clones \\
        --set env.track_per_seed=true --set finetune.actor_lr=2.54e-6 ... --out reports/noise_draws/NAME

OUT/runs/CELL_SEED/draw_D/ are the fine-tuning runs (resumable on the same recipe and clone, whose weights digest
OUT/runs/CELL_SEED/clone.json keeps; their checkpoints are not meant for git),
OUT/noise_draws.json and .md the result.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.common import exit_unless_clones, pinned_pool, study_params
from experiments.profiles import add_profile_argument
from experiments.studies.study_folder import check_clone, check_resumable
from rtrrl.cells import CELLS
from rtrrl.cli import add_params_arguments
from rtrrl.comparison import paired_change
from rtrrl.config import Params, params_to_dict
from rtrrl.tasks import DEFAULT_TASK, TASKS

#: Draw d of clone seed s uses noise seed s + DRAW_STRIDE·d (as `finetune_study.py --noise-seed-offset`).
DRAW_STRIDE = 100


def clone_folder(out: Path, cell: str, seed: int) -> Path:
    return out / "runs" / f"{cell}_{seed}"


def draw_folder(out: Path, cell: str, seed: int, draw: int) -> Path:
    return clone_folder(out, cell, seed) / f"draw_{draw}"


def returns(evaluation: Path) -> list[float]:
    return [e["return"] for e in json.loads(evaluation.read_text())["episodes"]]


def evaluated(params: Params, cell: str, seed: int, checkpoint: Path, out: Path) -> list[float]:
    """The evaluation returns of `checkpoint` (mode), kept in `out` (JSON) so that a rerun reads them back."""
    from rtrrl.stages import run_evaluate

    if not out.exists():
        run_evaluate(params, TASKS[DEFAULT_TASK], cell, seed, checkpoint=checkpoint, out=out)
    return returns(out)


def fine_tune_draw(cell: str, seed: int, draw: int, args: argparse.Namespace) -> list[float]:
    """Draw `draw` of (cell, seed): fine-tuned into its folder (resumes), then evaluated."""
    from rtrrl.stages import run_finetune

    folder = draw_folder(args.out, cell, seed, draw)
    if not (folder / "after.json").exists():
        run_finetune(args.params, TASKS[DEFAULT_TASK], cell, seed, checkpoint=args.checkpoints / f"{cell}_{seed}.eqx",
                     out=folder, progress=False, noise_seed=seed + DRAW_STRIDE * draw)
    return evaluated(args.params, cell, seed, folder / "actor.eqx", folder / "after.json")


def compare_draws(cell: str, seed: int, args: argparse.Namespace) -> dict:
    """The clone, its draws' weight changes and their mean (as is and rescaled), evaluated."""
    from rtrrl.checkpoint import load_model, save_model
    from rtrrl.perturb import cosine, flat_change, moved_by

    folder = clone_folder(args.out, cell, seed)
    clone_path = args.checkpoints / f"{cell}_{seed}.eqx"
    spec, clone, _ = load_model(clone_path)
    changes = [flat_change(clone, load_model(draw_folder(args.out, cell, seed, d) / "actor.eqx")[1])
               for d in range(args.draws)]
    norms = [float(np.linalg.norm(c)) for c in changes]
    mean = np.mean(changes, axis=0)
    row = {"cell": cell, "seed": seed, "before": evaluated(args.params, cell, seed, clone_path, folder / "before.json"),
           "draws": [returns(draw_folder(args.out, cell, seed, d) / "after.json") for d in range(args.draws)],
           "norms": norms, "mean_norm": float(np.linalg.norm(mean)),
           "cosines": {f"{i},{j}": cosine(changes[i], changes[j])
                       for i, j in itertools.combinations(range(args.draws), 2)}}
    scale = np.mean(norms) / row["mean_norm"] if row["mean_norm"] > 0 else 0.0
    for name, change in (("mean", mean), ("mean_rescaled", mean * scale)):
        path = folder / f"{name}.eqx"
        save_model(path, spec, moved_by(clone, change))
        row[name] = evaluated(args.params, cell, seed, path, folder / f"{name}.json")
    return row


def paired(before: list[float], after: list[float]) -> str:
    change, rose = paired_change(before, after)
    return f"{change:+.1f} ({rose} of {len(before)})"


def table(rows: list[dict]) -> str:
    """Markdown: per clone, each draw's paired change, the mean's and the rescaled mean's, the cosines."""
    draws = len(rows[0]["draws"])
    lines = ["| clone | before (mode) | " + " | ".join(f"draw {d}" for d in range(draws))
             + " | mean of the changes | mean, rescaled | ‖Δ_d‖ | cosines of the Δ_d: median [min, max] |",
             "|---|---|" + "---|" * draws + "---|---|---|---|"]
    for r in rows:
        cosines = list(r["cosines"].values())
        lines.append(f"| {r['cell']} {r['seed']} | {', '.join(f'{x:.0f}' for x in r['before'])} | "
                     + " | ".join(paired(r["before"], after) for after in r["draws"])
                     + f" | {paired(r['before'], r['mean'])} | {paired(r['before'], r['mean_rescaled'])} | "
                     + ", ".join(f"{n:.3f}" for n in r["norms"])
                     + f" | {np.median(cosines):+.2f} [{min(cosines):+.2f}, {max(cosines):+.2f}] |")
    pooled = lambda key: [x for r in rows for x in r[key]]
    lines.append(f"\nPooled over the clones: every draw "
                 f"{paired(pooled('before') * draws, [x for d in range(draws) for r in rows for x in r['draws'][d]])}; "
                 f"the mean of the changes {paired(pooled('before'), pooled('mean'))}; rescaled "
                 f"{paired(pooled('before'), pooled('mean_rescaled'))}.")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cell", choices=sorted(CELLS), required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--draws", type=int, default=4, help="fine-tuning runs per clone (noise seeds s + 100·d)")
    parser.add_argument("--checkpoints", type=Path,
                        default=Path("experiments/studies/archive/2026-12-21_paper-like-clones/checkpoints"),
                        help="the clones, CELL_SEED.eqx")
    add_profile_argument(parser)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side, one core each")
    add_params_arguments(parser)
    return parser


def parse_args(argv=None) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.draws < 2:
        parser.error(f"--draws must be ≥ 2 (draws are compared with each other), got {args.draws}")
    args.params = study_params(parser, args, eval_every_lap=False)
    exit_unless_clones(parser, args.checkpoints, [args.cell], args.seeds)
    return args


def main(argv=None):
    args = parse_args(argv)
    started = time.perf_counter()
    check_resumable(args.out, {"cell": args.cell, "checkpoints": str(args.checkpoints),
                               "params": params_to_dict(args.params)})
    for seed in args.seeds:  # each clone's draws fine-tune the clone they started with
        record = clone_folder(args.out, args.cell, seed) / "clone.json"
        digest = check_clone(record, args.checkpoints / f"{args.cell}_{seed}.eqx")
        record.parent.mkdir(parents=True, exist_ok=True)
        record.write_text(json.dumps({"clone": digest}))
    with pinned_pool(args.jobs) as pool:
        futures = {pool.submit(fine_tune_draw, args.cell, s, d, args): (s, d)
                   for s in args.seeds for d in range(args.draws)}
        for future in tqdm(futures, desc="noise draws", unit="run"):
            seed, draw = futures[future]
            tqdm.write(f"{args.cell} seed {seed}, draw {draw}: " + ", ".join(f"{x:.0f}" for x in future.result()))
        rows = list(tqdm(pool.map(compare_draws, [args.cell] * len(args.seeds), args.seeds,
                                  [args] * len(args.seeds)), total=len(args.seeds), desc="means", unit="clone"))
    text = table(rows)
    wall = time.perf_counter() - started
    (args.out / "noise_draws.json").write_text(json.dumps({"clones": rows, "wall_seconds_this_invocation": wall},
                                                          indent=1))
    (args.out / "noise_draws.md").write_text(text + "\n")
    print(text)
    print(f"wall time {wall / 60:.1f} min ({len(futures)} runs, {args.jobs} jobs)")


if __name__ == "__main__":
    main()
