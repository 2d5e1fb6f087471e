"""Recipes against a baseline over shared noise draws (a benchmark command, not a test): one table per study
question, from finetune_study.py folders made with --eval-every-lap on the same clones.

    python experiments/studies/arms_table.py --arm baseline A1 A2 A3 --arm reparam B1 B2 B3 [--arm ...] [--out T.md]

The first --arm is the baseline; every arm names one folder per noise draw, in the same order (draw d of every
arm used the same --noise-seed-offset, so its runs share the action noise and the critic's initialisation). Per
cell and arm: the median after lap 10 in each draw at our k = 0.1 and at the authors' k_eff = 0.2, the same after
the best lap (`finetune_study.best_lap`), the paired change against the baseline over the draws' episodes
(median of after_arm − after_baseline, and in how many the arm ended higher), the median speed and centreline
distance after; and whether the arm meets issue 35's target: in every draw the cell's median at k = 0.1 at
least the scripted demonstrator's (its median over the same tracks) and above the baseline's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from experiments.studies.compare_studies import episode_pairs, study_k
from experiments.studies.finetune_study import best_lap, rescored_episodes
from experiments.studies.study_folder import OURS_AND_AUTHORS, load_runs

CELLS = ("ctrnn", "lru", "lrcssm")


def arm_rows(folders: list[Path], baseline: list[Path], cell: str) -> dict:
    """The numbers of one arm (a folder per draw) for one cell; see the module docstring."""
    row = {"lap_10": {}, "best_lap": {}, "paired": None}
    pairs, speed, centre = [], [], []
    for folder, base in zip(folders, baseline, strict=True):
        k = study_k(folder)
        runs = [r for r in load_runs(folder, [cell], [0, 1, 2, 3, 4], finished_only=True) if "after" in r]
        if not runs:
            continue
        for kk in OURS_AND_AUTHORS:
            after = np.concatenate([rescored_episodes(r["after"], k, kk) for r in runs])
            row["lap_10"].setdefault(str(kk), []).append(float(np.median(after)))
            bests = [best_lap(r, k, kk) for r in runs]
            best = float(np.median(np.concatenate(bests))) if all(b is not None for b in bests) else float("nan")
            row["best_lap"].setdefault(str(kk), []).append(best)
        speed += [e["mean_speed"] for r in runs for e in r["after"]]
        centre += [e["mean_centre_distance"] for r in runs for e in r["after"]]
        if folder != base:
            base_runs = load_runs(base, [cell], [0, 1, 2, 3, 4], finished_only=True)
            pairs += episode_pairs(base_runs, runs)
    row["speed"], row["centre_distance"] = float(np.median(speed)), float(np.median(centre))
    if pairs:
        _, after_base, after_arm = np.array(pairs).T
        row["paired"] = {"median": float(np.median(after_arm - after_base)),
                         "higher": int(np.sum(after_arm > after_base)), "episodes": len(pairs)}
    return row


def target_met(row: dict, baseline_row: dict, demonstrator: float, draws: int) -> bool:
    ours, base = row["lap_10"].get("0.1", []), baseline_row["lap_10"].get("0.1", [])
    return len(ours) == draws and all(m >= demonstrator and m > b for m, b in zip(ours, base, strict=True))


def table(arms: dict[str, list[Path]]) -> tuple[dict, list[str]]:
    names = list(arms)
    baseline = arms[names[0]]
    drivers = baseline[0] / "scripted_drivers.json"  # finetune_study.scripted_reference's, on the same tracks
    demonstrator = (float(np.median([r["return"] for r in json.loads(drivers.read_text())["average-human"]]))
                    if drivers.exists() else float("nan"))
    fmt = lambda values: " / ".join(f"{v:.1f}" for v in values)
    lines = [f"Per cell: the median after lap 10 and after the best lap, per draw (d1 / d2 / …), at k = 0.1 and 0.2; "
             f"the paired change against {names[0]} over the draws' episodes (arm higher); speed and centreline "
             f"distance after; target: every draw's lap-10 median at k = 0.1 ≥ the demonstrator's {demonstrator:.1f} "
             f"and above {names[0]}'s.", "",
             "| cell | recipe | lap 10, k = 0.1 | best lap, k = 0.1 | lap 10, k = 0.2 | best lap, k = 0.2 | paired Δ "
             f"vs {names[0]} (higher) | speed | centreline distance | target |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    summary = {}
    for cell in CELLS:
        rows = {name: arm_rows(folders, baseline, cell) for name, folders in arms.items()}
        for name, row in rows.items():
            if not row["lap_10"]:
                continue
            row["target"] = target_met(row, rows[names[0]], demonstrator, len(baseline))
            paired = row["paired"]
            paired_text = ("" if paired is None
                           else f"{paired['median']:+.1f} ({paired['higher']} of {paired['episodes']})")
            lines.append(f"| {cell} | {name} | {fmt(row['lap_10']['0.1'])} | {fmt(row['best_lap']['0.1'])} | "
                         f"{fmt(row['lap_10']['0.2'])} | {fmt(row['best_lap']['0.2'])} | {paired_text} | "
                         f"{row['speed']:.1f} | {row['centre_distance']:.2f} | {'met' if row['target'] else 'no'} |")
            summary.setdefault(cell, {})[name] = row
    return summary, lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arm", nargs="+", action="append", required=True, metavar=("NAME", "FOLDER"),
                        help="a recipe's name and its finetune_study.py folders, one per noise draw (the first "
                             "--arm: the baseline)")
    parser.add_argument("--out", type=Path, help="also write the table (Markdown) here, and its numbers beside (.json)")
    args = parser.parse_args(argv)
    arms = {arm[0]: [Path(f) for f in arm[1:]] for arm in args.arm}
    draws = {len(folders) for folders in arms.values()}
    if len(draws) != 1:
        parser.error("every --arm needs one folder per noise draw, as many as the baseline's")
    summary, lines = table(arms)
    print("\n".join(lines))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
        args.out.with_suffix(".json").write_text(json.dumps({"arms": {k: [str(f) for f in v] for k, v in arms.items()},
                                                             **summary}, indent=1))


if __name__ == "__main__":
    main()
