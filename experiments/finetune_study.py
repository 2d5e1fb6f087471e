"""Fine-tuning study (a benchmark command, not a test): every clone of the clone study fine-tuned on CarRacing
with one recipe, and the table of the evaluation before → after per cell, beside the paper's.

    python experiments/finetune_study.py --profile capped_shaped --out reports/finetune_study/capped_shaped
    python experiments/finetune_study.py --profile capped_shaped --set env.new_track_every_lap=true --out ...
    python experiments/finetune_study.py --algo ppo --profile capped_shaped --out ...      # the PPO baseline

Per (cell, seed): the clone `CHECKPOINTS/CELL_SEED.eqx` (made by experiments/clone_study.py) is evaluated with
the mode action on the evaluation tracks, fine-tuned for the profile's laps (RTRRL, or PPO with --algo ppo),
and evaluated again. Each run's result is OUT/runs/CELL_SEED.json, so a killed study resumes where it
stopped (under the same recipe, stored in OUT/settings.json: anything else is refused). OUT/finetune_study.md
and .json hold the table: per cell, median [IQR] over seeds × tracks before and after, the change of the
median, how many seeds' medians rose, and the paper's mean ± std after fine-tuning.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from common import pinned_pool
from study_folder import check_resumable, load_runs, quartiles, save_run, todo
from tqdm import tqdm

from rtrrl.cells import CELLS
from rtrrl.cli import add_params_arguments, params_from_args
from rtrrl.config import ConfigError, load_params, params_to_dict
from rtrrl.paper import CARRACING_AFTER_FINETUNING
from rtrrl.tasks import DEFAULT_TASK, TASKS

ROOT = Path(__file__).resolve().parents[1]



def run_one(cell: str, seed: int, args: argparse.Namespace) -> dict:
    """Evaluate the clone, fine-tune it, evaluate the result; written to OUT/runs/CELL_SEED.json."""
    from rtrrl.stages import run_evaluate, run_finetune

    task, params = TASKS[DEFAULT_TASK], args.params
    checkpoint = args.checkpoints / f"{cell}_{seed}.eqx"
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        before = run_evaluate(params, task, cell, seed, checkpoint=checkpoint, out=Path(folder) / "before.json")
        stage = "ppo" if args.algo == "ppo" else "finetune"
        result = run_finetune(params, task, cell, seed, stage=stage, checkpoint=checkpoint, out=Path(folder) / "run",
                              progress=False)
        after = run_evaluate(params, task, cell, seed, checkpoint=Path(folder) / "run" / "actor.eqx",
                             out=Path(folder) / "after.json")
    row = {"cell": cell, "seed": seed, "before": before["episodes"], "after": after["episodes"],
           "laps": result["laps"], "seconds": time.perf_counter() - started}
    return save_run(args.out, row)


def summarise(runs: list[dict], cells: list[str], algo: str) -> tuple[dict, str]:
    """Per cell: before and after (median, IQR over seeds × tracks), Δ median, seeds improved; JSON and Markdown."""
    summary, lines = {}, [
        "| cell | before (mode) | after | Δ median | seeds whose median rose | speed before → after | paper after (mean ± std) |",
        "|---|---|---|---|---|---|---|",
    ]
    for cell in cells:
        mine = [r for r in runs if r["cell"] == cell]
        if not mine:
            continue
        returns = {when: [e["return"] for r in mine for e in r[when]] for when in ("before", "after")}
        speed = {when: float(np.median([e["mean_speed"] for r in mine for e in r[when]])) for when in ("before", "after")}
        rose = sum(np.median([e["return"] for e in r["after"]]) > np.median([e["return"] for e in r["before"]])
                   for r in mine)
        delta = float(np.median(returns["after"]) - np.median(returns["before"]))
        mean, std = CARRACING_AFTER_FINETUNING[algo.upper()][cell]
        summary[cell] = {"seeds": sorted(r["seed"] for r in mine), "median_before": float(np.median(returns["before"])),
                         "median_after": float(np.median(returns["after"])), "delta_median": delta,
                         "seeds_improved": int(rose), "speed_before": speed["before"], "speed_after": speed["after"],
                         "returns_before": returns["before"], "returns_after": returns["after"]}
        lines.append(f"| {cell} | {quartiles(returns['before'])} | {quartiles(returns['after'])} | {delta:+.1f} | "
                     f"{rose} of {len(mine)} | {speed['before']:.0f} → {speed['after']:.0f} | {mean:.1f} ± {std:.1f} |")
    return summary, "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=["ctrnn", "lru", "lrcssm"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--checkpoints", type=Path, default=Path("reports/clone_study/checkpoints"),
                        help="the clones, CELL_SEED.eqx (experiments/clone_study.py)")
    parser.add_argument("--profile", help="profile name (experiments/profiles/NAME.yaml) or YAML file over the "
                                          "paper profile")
    parser.add_argument("--algo", choices=["rtrrl", "ppo"], default="rtrrl")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--jobs", type=int, default=2, help="(cell, seed) runs side by side, one core each")
    parser.add_argument("--eval-every-lap", action="store_true",
                        help="also evaluate the mode after every lap (laps.jsonl's eval_returns; ≈ 3 episodes per lap)")
    add_params_arguments(parser)
    return parser


def parse_args(argv=None) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    start = None
    if args.profile:
        path = Path(args.profile)
        path = path if path.suffix in (".yaml", ".yml") else ROOT / "experiments/profiles" / f"{args.profile}.yaml"
        try:
            start = load_params(ROOT / "experiments/profiles/paper.yaml", path)
        except ConfigError as err:
            parser.exit(1, f"error: {err}\n")
    params = params_from_args(parser, args, [], TASKS[DEFAULT_TASK], start=start)
    args.params = dataclasses.replace(params, env=dataclasses.replace(params.env, eval_every_lap=args.eval_every_lap))
    missing = [f"{c}_{s}.eqx" for c in args.cells for s in args.seeds if not (args.checkpoints / f"{c}_{s}.eqx").exists()]
    if missing:
        parser.exit(1, f"error: {args.checkpoints}: missing {', '.join(missing)}; make them with: "
                       f"python experiments/clone_study.py\n")
    return args


def main(argv=None):
    args = parse_args(argv)
    started = time.perf_counter()
    check_resumable(args.out, {"algo": args.algo, "params": params_to_dict(args.params)})  # the recipe
    missing = todo(args.out, args.cells, args.seeds)
    with pinned_pool(args.jobs) as pool:
        futures = [pool.submit(run_one, cell, seed, args) for cell, seed in missing]
        for future in tqdm(futures, desc="fine-tuning study", unit="run"):
            r = future.result()
            tqdm.write(f"{r['cell']} seed {r['seed']}: " + ", ".join(f"{e['return']:.0f}" for e in r["before"]) + " → "
                       + ", ".join(f"{e['return']:.0f}" for e in r["after"]) + f" ({r['seconds']:.0f} s)")
    runs = load_runs(args.out, args.cells, args.seeds)
    summary, table = summarise(runs, args.cells, args.algo)
    wall = time.perf_counter() - started
    (args.out / "finetune_study.json").write_text(json.dumps({**summary, "wall_seconds_this_invocation": wall}, indent=1))
    (args.out / "finetune_study.md").write_text(table + "\n")
    print(table)
    print(f"wall time {wall / 60:.1f} min ({len(missing)} runs, {args.jobs} jobs)")


if __name__ == "__main__":
    main()
