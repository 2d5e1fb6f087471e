"""LineTracking clone study (a benchmark command, not a test): the clones of the paper's second experiment, every
cell × seed made and evaluated as the pipeline makes them (`rtrrl.stages`: the demonstrations, BC and evaluation
of `dvc repro lt_pretrain lt_evaluate_pretrained`), each evaluation logged to MCAP and cut into laps from the log.

    python experiments/studies/linetracking_clones.py --out experiments/studies/archive/DATE_linetracking-clones
    python experiments/studies/linetracking_clones.py --cells lrcssm --seeds 0 --set pretrain.epochs=8 --out /tmp/lt

Per (cell, seed): BC on OUT/demos (`linetracking.sessions` sessions of the scripted non-experts, recorded once),
the clone OUT/checkpoints/CELL_SEED.eqx, then `linetracking.eval_laps` laps on the evaluation layout with the mode
action, logged to OUT/logs/CELL_SEED.mcap and cut into laps by `rtrrl.logs.laps.segment_laps` (the start/finish
crossings in the pose stream, interventions flagged by the operator topic). OUT/runs/CELL_SEED.json keeps the BC
history, the evaluation's episodes and the log's laps, so a killed study resumes where it stopped (under the same
settings, stored in OUT/settings.json: anything else is refused); checkpoints and logs are not meant for git.
OUT/linetracking_clones.md and .json hold the table: per cell, over seeds × laps, the cumulative reward per lap,
the interventions per lap (and how many seeds' median is ≤ 1), the laps completed per seed, the mean and largest
distance from the line, the off-line fraction, the mode's σ and the BC epoch kept; the demonstrations' sessions
beside them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from experiments.common import pinned_pool, study_params
from experiments.profiles import add_profile_argument
from experiments.studies.study_folder import check_resumable, load_runs, quartiles, save_run, todo
from rtrrl.cells import CELLS
from rtrrl.cli import add_params_arguments
from rtrrl.config import params_to_dict
from rtrrl.tasks import TASKS

TASK = TASKS["linetracking"]
#: The params sections a clone depends on: the study's settings.
SECTIONS = ("model", "pretrain", "demos", "linetracking")


def checkpoint_file(out: Path, cell: str, seed: int) -> Path:
    return out / "checkpoints" / f"{cell}_{seed}.eqx"


def log_file(out: Path, cell: str, seed: int) -> Path:
    return out / "logs" / f"{cell}_{seed}.mcap"


def evaluate_laps(params, cell: str, seed: int, checkpoint: Path, log: Path) -> dict:
    """The evaluation of `checkpoint` (`rtrrl.stages.run_evaluate`) logged to the MCAP file `log` (its summary
    beside it), and that log cut into laps: {"episodes": the evaluation's rows, "laps": `Lap`s as dicts}."""
    from rtrrl.logs.laps import segment_laps
    from rtrrl.logs.reader import read_run_log
    from rtrrl.stages import run_evaluate

    log.parent.mkdir(parents=True, exist_ok=True)
    evaluation = run_evaluate(params, TASK, cell, seed, checkpoint=checkpoint, out=log.with_suffix(".json"), log=log)
    return {"episodes": evaluation["episodes"],
            "laps": [dataclasses.asdict(lap) for lap in segment_laps(read_run_log(log))]}


def run_one(cell: str, seed: int, params, out: Path) -> dict:
    """BC of one (cell, seed), its evaluation and the evaluation log's laps; written to OUT/runs/CELL_SEED.json."""
    from rtrrl.stages import run_pretrain

    started = time.perf_counter()
    checkpoint = checkpoint_file(out, cell, seed)
    history = run_pretrain(params, TASK, cell, seed, demos=out / "demos", out=checkpoint)["history"]
    trained = time.perf_counter()
    evaluated = evaluate_laps(params, cell, seed, checkpoint, log_file(out, cell, seed))
    return save_run(out, {"cell": cell, "seed": seed, "history": history, **evaluated,
                          "bc_seconds": trained - started, "eval_seconds": time.perf_counter() - trained})


def kept_epoch(history: list[dict]) -> dict:
    """The epoch BC kept: the one marked best by its selection score (pretrain.keep_best), else the last."""
    return next((row for row in history if row.get("best")), history[-1])


def summarise(runs: list[dict], cells: list[str], demos: list[dict]) -> tuple[dict, str]:
    """Per cell, over seeds × laps of the evaluation log: the table as JSON and as Markdown."""
    summary, lines = {}, [
        "| cell | reward per lap | interventions per lap | seeds with ≤ 1 per lap | laps completed per seed | "
        "mean distance [m] | max distance [m] | off the line | σ of the mode (per action) | BC epoch kept |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells:
        mine = [r for r in runs if r["cell"] == cell]
        if not mine:
            continue
        laps = [lap for r in mine for lap in r["laps"]]
        per_seed = [np.median([lap["interventions"] for lap in r["laps"]]) for r in mine]
        completed = [sum(lap["complete"] for lap in r["laps"]) for r in mine]
        episodes = [e for r in mine for e in r["episodes"]]
        epochs = [kept_epoch(r["history"])["epoch"] for r in mine]
        row = {
            "seeds": sorted(r["seed"] for r in mine),
            "median_reward_per_lap": float(np.median([lap["reward"] for lap in laps])),
            "median_interventions_per_lap": float(np.median([lap["interventions"] for lap in laps])),
            "seeds_at_most_one_intervention": int(sum(m <= 1 for m in per_seed)),
            "median_laps_completed": float(np.median(completed)),
            "median_mean_distance": float(np.median([lap["mean_distance"] for lap in laps])),
            "median_max_distance": float(np.median([lap["max_distance"] for lap in laps])),
            "off_line_fraction": float(np.median([e["off_line_fraction"] for e in episodes])),
            "sigma": np.median([e["sigma"] for e in episodes], axis=0).tolist(),
            "epochs_kept": epochs,
        }
        summary[cell] = row
        lines.append(
            f"| {cell} | {quartiles([lap['reward'] for lap in laps])} | "
            f"{quartiles([lap['interventions'] for lap in laps])} | {row['seeds_at_most_one_intervention']} of "
            f"{len(mine)} | {row['median_laps_completed']:.0f} of {len(mine[0]['episodes'])} | "
            f"{row['median_mean_distance']:.3f} | {row['median_max_distance']:.3f} | {row['off_line_fraction']:.2f} | "
            + ", ".join(f"{s:.2f}" for s in row["sigma"]) + f" | {', '.join(map(str, epochs))} |")
    lines += ["", "The demonstrations (one session per row: its scripted style and layout; reward per lap = the "
              "session's reward over its laps completed):", "",
              "| session | driver | layout | frames | reward | laps | reward per lap | interventions |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {d['episode']} | {d['driver']} | {d['layout']} | {d['frames']} | {d['return']:.1f} | {d['laps']} | "
              + (f"{d['return'] / d['laps']:.1f}" if d["laps"] else "—") + f" | {d['interventions']} |"
              for d in demos]
    return summary, "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=["ctrnn", "lrcssm", "lru"],
                        help="in the order they run (default: the cells the paper fine-tunes first)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", type=Path, required=True,
                        help="the study's folder, e.g. experiments/studies/archive/DATE_QUESTION (resumable)")
    parser.add_argument("--jobs", type=int, default=2, help="(cell, seed) runs side by side, one core each")
    add_profile_argument(parser)
    add_params_arguments(parser)
    return parser


def main(argv=None):
    from rtrrl.stages import run_demos

    parser = build_parser()
    args = parser.parse_args(argv)
    params = study_params(parser, args, eval_every_lap=False)
    started = time.perf_counter()
    everything = params_to_dict(params)
    check_resumable(args.out, {"params": {section: everything[section] for section in SECTIONS}})
    if not (args.out / "demos" / "summary.json").exists():
        run_demos(params, TASK, out=args.out / "demos")
    missing = todo(args.out, args.cells, args.seeds)
    from tqdm import tqdm

    with pinned_pool(args.jobs) as pool:  # every worker pinned: results must not depend on the core count
        futures = [pool.submit(run_one, cell, seed, params, args.out) for cell, seed in missing]
        for future in tqdm(futures, desc="LineTracking clone study", unit="run"):
            r = future.result()
            tqdm.write(f"{r['cell']} seed {r['seed']}: reward per lap "
                       + ", ".join(f"{lap['reward']:.0f}" for lap in r["laps"]) + "; interventions "
                       + ", ".join(str(lap["interventions"]) for lap in r["laps"])
                       + f" (BC {r['bc_seconds']:.0f} s, evaluation {r['eval_seconds']:.0f} s)")
    runs = load_runs(args.out, args.cells, args.seeds, finished_only=True)
    demos = json.loads((args.out / "demos" / "summary.json").read_text())
    summary, table = summarise(runs, args.cells, demos)
    wall = time.perf_counter() - started
    (args.out / "linetracking_clones.json").write_text(json.dumps({**summary, "wall_seconds_this_invocation": wall},
                                                                  indent=1))
    (args.out / "linetracking_clones.md").write_text(table + "\n")
    print(table)
    print(f"wall time {wall / 60:.1f} min ({len(missing)} runs, {args.jobs} jobs)")


if __name__ == "__main__":
    main()
