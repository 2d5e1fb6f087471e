"""LineTracking fine-tuning study (a benchmark command, not a test): the clones of a LineTracking clone study
(experiments/studies/linetracking_clones.py) fine-tuned with RTRRL as the pipeline does it (`rtrrl.stages.run_finetune`,
the `lt_finetune` / `lt_shift` stages), and evaluated again with the clone study's own evaluation.

    python experiments/studies/linetracking_finetune.py --clones $A/2026-12-24_linetracking-clones --out OUT
    python experiments/studies/linetracking_finetune.py --stage shift --cells ctrnn --clones … --out OUT  # the shift

Per (cell, seed) of `--cells` (default: CT-RNN and LrcSSM, the cells the paper fine-tunes): `linetracking.laps`
laps of RTRRL from the clone CLONES/checkpoints/CELL_SEED.eqx (its weights digest is kept: another clone is
refused; a run that diverges, `RunDiverged`, is recorded as such and counted), each lap's cumulative reward and
interventions (the lap is the simulator's episode), then the fine-tuned
actor evaluated on the evaluation layout, logged to MCAP and cut into laps as the clone's evaluation was, so that
lap i after is paired with the clone's lap i. With `--stage shift` (or `shift_sun`) the run is the shift experiment
instead (the steering offset `linetracking.shift_rad` from step `linetracking.shift_after_steps` on, for
`linetracking.shift_laps` laps; with the sun too), with no evaluation after. `--noise-seed-offset N` draws the
action noise and the critic's initialisation from seed s + N: another noise draw of the same recipe.
OUT/runs/CELL_SEED.json (the run folder OUT/runs/CELL_SEED/ is not meant for git), resumable under the same
settings; OUT/linetracking_finetune.md and .json hold the table: per cell, the reward per lap before and after, the
paired change, the interventions per lap, and the fine-tuning laps (first, lowest, last, best); for a shift, the
paper's three numbers: the last lap before the shift, the first fully shifted lap and the best one.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from experiments.common import pinned_pool, study_params
from experiments.profiles import add_profile_argument
from experiments.studies.linetracking_clones import evaluate_laps
from experiments.studies.study_folder import (
    check_clone,
    check_resumable,
    load_runs,
    quartiles,
    run_file,
    save_run,
    todo,
)
from rtrrl.cells import CELLS
from rtrrl.cli import add_params_arguments
from rtrrl.config import params_to_dict
from rtrrl.tasks import TASKS

TASK = TASKS["linetracking"]
STAGES = ("finetune", "shift", "shift_sun")
LAP_KEYS = ("return", "steps", "intervention", "distance", "steering_shifted")


def run_one(cell: str, seed: int, clone: str, params, args: argparse.Namespace) -> dict:
    """Fine-tune one clone (and evaluate it after, at the plain stage); written to OUT/runs/CELL_SEED.json."""
    from rtrrl.stages import run_finetune
    from rtrrl.train.lap_run import RunDiverged

    started = time.perf_counter()
    folder = args.out / "runs" / f"{cell}_{seed}"
    try:
        result = run_finetune(params, TASK, cell, seed, stage=args.stage, out=folder, progress=False,
                              checkpoint=args.clones / "checkpoints" / f"{cell}_{seed}.eqx",
                              noise_seed=seed + args.noise_seed_offset)
    except RunDiverged as err:  # a result of the recipe: recorded, not evaluated, not retried
        return save_run(args.out, {"cell": cell, "seed": seed, "clone": clone, "diverged": str(err),
                                   "seconds": time.perf_counter() - started})
    row = {"cell": cell, "seed": seed, "clone": clone,
           "laps": [{k: lap[k] for k in LAP_KEYS if k in lap} for lap in result["laps"]]}
    if args.stage == "finetune":
        evaluated = evaluate_laps(params, cell, seed, folder / "actor.eqx", args.out / "logs" / f"{cell}_{seed}.mcap")
        row |= {"episodes": evaluated["episodes"], "after": evaluated["laps"]}
    return save_run(args.out, row | {"seconds": time.perf_counter() - started})


def shift_numbers(laps: list[dict]) -> dict | None:
    """The paper's shift table for one run: the last lap without the shift, the first fully shifted lap and the
    best fully shifted lap (cumulative reward); None when the run has no fully shifted lap."""
    unshifted = [lap["return"] for lap in laps if lap.get("steering_shifted", 0) == 0]
    shifted = [lap["return"] for lap in laps if lap.get("steering_shifted", 0) >= lap["steps"]]
    if not shifted:
        return None
    return {"initial": unshifted[-1] if unshifted else float("nan"), "first": shifted[0], "best": max(shifted)}


def summarise(runs: list[dict], clones: dict, cells: list[str], stage: str) -> tuple[dict, str]:
    """Per cell: the table as JSON and as Markdown (see the module docstring)."""
    summary, lines = {}, []
    if stage == "finetune":
        lines = ["| cell | clone: reward per lap | after | paired Δ per lap (rose) | interventions per lap, clone → "
                 "after | fine-tuning laps: first / lowest / last / best (median over seeds) | seeds |",
                 "|---|---|---|---|---|---|---|"]
    else:
        lines = ["| cell | last lap before the shift | first fully shifted lap | best shifted lap | seeds |",
                 "|---|---|---|---|---|"]
    for cell in cells:
        diverged = sum("diverged" in r for r in runs if r["cell"] == cell)
        mine = [r for r in runs if r["cell"] == cell and "diverged" not in r]
        seeds = f"{len(mine)}" + (f" ({diverged} diverged)" if diverged else "")
        if not mine:
            summary[cell] = {"diverged": diverged}
            lines.append(f"| {cell} | " + " | ".join(["—"] * (3 if stage != "finetune" else 5)) + f" | {seeds} |")
            continue
        curves = np.array([[lap["return"] for lap in r["laps"]] for r in mine])
        if stage != "finetune":
            numbers = [n for n in (shift_numbers(r["laps"]) for r in mine) if n is not None]
            row = {k: float(np.median([n[k] for n in numbers])) for k in ("initial", "first", "best")}
            summary[cell] = row | {"per_seed": numbers, "diverged": diverged}
            lines.append(f"| {cell} | {row['initial']:.0f} | {row['first']:.0f} | {row['best']:.0f} | {seeds} |")
            continue
        before = {r["seed"]: clones[(cell, r["seed"])]["laps"] for r in mine}
        pairs = [(b["reward"], a["reward"]) for r in mine for b, a in zip(before[r["seed"]], r["after"], strict=False)]
        delta = [a - b for b, a in pairs]
        fine = {"first": curves[:, 0], "lowest": curves.min(1), "last": curves[:, -1], "best": curves.max(1)}
        interventions = {"before": float(np.median([lap["interventions"] for r in mine for lap in before[r["seed"]]])),
                         "after": float(np.median([lap["interventions"] for r in mine for lap in r["after"]]))}
        row = {"before": float(np.median([b for b, _ in pairs])), "after": float(np.median([a for _, a in pairs])),
               "paired_delta": float(np.median(delta)), "rose": int(sum(d > 0 for d in delta)), "pairs": len(delta),
               "interventions_before": interventions["before"], "interventions_after": interventions["after"],
               "finetune_laps": {k: float(np.median(v)) for k, v in fine.items()},
               "median_curve": np.median(curves, axis=0).tolist(), "diverged": diverged}
        summary[cell] = row
        lines.append(
            f"| {cell} | {quartiles([b for b, _ in pairs])} | {quartiles([a for _, a in pairs])} | "
            f"{row['paired_delta']:+.1f} ({row['rose']} of {row['pairs']}) | {row['interventions_before']:.1f} → "
            f"{row['interventions_after']:.1f} | " + " / ".join(f"{v:.0f}" for v in row["finetune_laps"].values())
            + f" | {seeds} |")
    return summary, "\n".join(lines)


def figure(runs: list[dict], cells: list[str], path: Path, title: str) -> None:
    """The cumulative reward of every fine-tuning lap, per cell: the median over seeds and each seed thin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, cell in enumerate(cells):
        curves = [[lap["return"] for lap in r["laps"]] for r in runs if r["cell"] == cell and "diverged" not in r]
        if not curves:
            continue
        colour = f"C{i}"
        for curve in curves:
            ax.plot(curve, color=colour, alpha=0.25, linewidth=0.8)
        ax.plot(np.median(curves, axis=0), color=colour, marker=".", label=f"{cell} (median of {len(curves)})")
    ax.set(xlabel="fine-tuning lap", ylabel="cumulative reward per lap", title=title)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clones", type=Path, required=True,
                        help="a LineTracking clone study's folder (its checkpoints/ and runs/)")
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=["ctrnn", "lrcssm"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--stage", choices=STAGES, default="finetune",
                        help="fine-tuning, or the shift experiment (shift_sun: with the sun)")
    parser.add_argument("--noise-seed-offset", type=int, default=0,
                        help="the action noise and critic initialisation of clone seed s from seed s + N")
    parser.add_argument("--out", type=Path, required=True, help="the study's folder (resumable)")
    parser.add_argument("--jobs", type=int, default=2, help="(cell, seed) runs side by side, one core each")
    add_profile_argument(parser)
    add_params_arguments(parser)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    params = study_params(parser, args, eval_every_lap=False)
    missing_clones = [f"{c}_{s}" for c in args.cells for s in args.seeds
                      if not (args.clones / "checkpoints" / f"{c}_{s}.eqx").exists()
                      or not run_file(args.clones, c, s).exists()]
    if missing_clones:
        parser.exit(1, f"error: {args.clones}: no clone or no clone result for {', '.join(missing_clones)}; make them "
                       f"with: python experiments/studies/linetracking_clones.py --out {args.clones}\n")
    started = time.perf_counter()
    everything = params_to_dict(params)
    check_resumable(args.out, {"stage": args.stage, "noise_seed_offset": args.noise_seed_offset,
                               "params": {k: everything[k] for k in ("model", "finetune", "linetracking")}})
    digests = {(c, s): check_clone(run_file(args.out, c, s), args.clones / "checkpoints" / f"{c}_{s}.eqx")
               for c in args.cells for s in args.seeds}
    missing = todo(args.out, args.cells, args.seeds)
    from tqdm import tqdm

    with pinned_pool(args.jobs) as pool:  # every worker pinned: results must not depend on the core count
        futures = [pool.submit(run_one, c, s, digests[c, s], params, args) for c, s in missing]
        for future in tqdm(futures, desc=f"LineTracking {args.stage} study", unit="run"):
            r = future.result()
            if "diverged" in r:
                tqdm.write(f"{r['cell']} seed {r['seed']}: {r['diverged']}")
                continue
            tqdm.write(f"{r['cell']} seed {r['seed']}: laps " + ", ".join(f"{lap['return']:.0f}" for lap in r["laps"])
                       + ("; after " + ", ".join(f"{lap['reward']:.0f}" for lap in r["after"]) if "after" in r else "")
                       + f" ({r['seconds']:.0f} s)")
    runs = load_runs(args.out, args.cells, args.seeds)
    clones = {(r["cell"], r["seed"]): r for r in load_runs(args.clones, args.cells, args.seeds)}
    summary, table = summarise(runs, clones, args.cells, args.stage)
    figure(runs, args.cells, args.out / "linetracking_finetune.png", f"{args.stage}: {args.out.name}")
    wall = time.perf_counter() - started
    (args.out / "linetracking_finetune.json").write_text(
        json.dumps({**summary, "wall_seconds_this_invocation": wall}, indent=1))
    (args.out / "linetracking_finetune.md").write_text(table + "\n")
    print(table)
    print(f"wall time {wall / 60:.1f} min ({len(missing)} runs, {args.jobs} jobs)")


if __name__ == "__main__":
    main()
