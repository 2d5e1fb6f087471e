"""Clone study (a benchmark command, not a test): demonstrations → behaviour cloning → closed-loop evaluation
for every cell × seed on CarRacing, and the table of how well the clones drive.

    python experiments/studies/clone_study.py --out OUT                        # 3 cells x 5 seeds
    python experiments/studies/clone_study.py --epochs 8 --select-by val_loss --out OUT     # the paper-like clones
    python experiments/studies/clone_study.py --cells lrcssm --seeds 0 1 --out /tmp/study --epochs 10

Per (cell, seed): BC on the same demonstrations (3 x 1000 frames of the scripted driver, recorded once into
OUT/demos), then one episode per evaluation track with the mode action (the paper's evaluation) and one with
sampled actions (what on-policy fine-tuning executes), and σ on the demonstration frames. Each run's result is
OUT/runs/CELL_SEED.json and its clone OUT/checkpoints/CELL_SEED.eqx, so a killed study resumes where it stopped
(under the same settings, stored in OUT/settings.json with the driver's: anything else is refused), and in a
fresh clone of the repository (results committed, checkpoints not) the same command rebuilds the clones;
OUT/clone_study.md and .json hold the table: per cell, median and IQR over seeds × tracks of the modified and
standard return, laps finished per seed (median over seeds of the tracks finished), the off-road fraction and σ.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from experiments.common import PENALTY_K_FLAG, add_groups, pinned_pool
from experiments.pretrain import add_pretrain_arguments
from experiments.studies.study_folder import (
    check_resumable,
    load_runs,
    medians_at_scales,
    penalty_scales,
    quartiles,
    run_file,
    save_run,
)
from rtrrl.cells import CELLS
from rtrrl.cli import add_params_arguments, params_from_args
from rtrrl.config import get_key
from rtrrl.envs.carracing import EVAL_SEEDS
from rtrrl.tasks import DEFAULT_TASK, TASKS

ACTIONS = ("steer", "gas", "brake")


def record_demos(folder: Path, episodes: int, frames: int, driver_seed: int) -> None:
    from experiments import demos

    demos.main(["--out", str(folder), "--episodes", str(episodes), "--frames", str(frames),
                "--seed", str(driver_seed)])


RESUMABLE = ("cells", "seeds", "jobs", "out", "renderer")  # may change between invocations of one study (same frames)


def settings(args: argparse.Namespace) -> dict:
    """The study's arguments as JSON values, a flag's value being its params key's."""
    values = {k: v for k, v in vars(args).items() if k in OWN_ARGUMENTS}
    values |= {flag.name.lstrip("-").replace("-", "_"): get_key(args.params, flag.key) for flag in args.flags}
    return json.loads(json.dumps(values, default=str))


def study_settings(args: argparse.Namespace) -> dict:
    """What every run of a study shares: its settings (but RESUMABLE) and the scripted driver's settings."""
    from dataclasses import asdict

    from rtrrl.envs.drivers import AverageHumanDriver

    driver = asdict(AverageHumanDriver(seed=args.driver_seed))
    driver.pop("rng", None)
    return {k: v for k, v in settings(args).items() if k not in RESUMABLE} | {"driver": json.loads(json.dumps(driver))}


def demo_sigma(model, policy, episodes) -> list[float]:
    """Median σ per action dimension over the demonstration frames (the actor run along each recording)."""
    import jax
    import jax.numpy as jnp

    @jax.jit
    def sigmas(obs):
        def body(state, frame):
            state, z = model.actor.step(state, model.encode(frame))
            return state, policy.split(z)[1]

        return jax.lax.scan(body, model.actor.cell.init_state(), obs)[1]

    return np.median(np.concatenate([np.asarray(sigmas(jnp.asarray(o))) for o, _ in episodes]), axis=0).tolist()


def episode_row(result: dict) -> dict:
    """One evaluation episode: returns, lap finished, steps, σ, mean speed and off-road fraction."""
    from rtrrl.envs.carracing import trace_summary

    return {"track": result["seed"], "return": result["return"],
            "return_standard": result["info"].get("reward_standard", 0.0),
            "lap_finished": bool(result["info"].get("lap_finished", 0.0)),
            "steps": result["steps"], "sigma": result["sigma"], **trace_summary(result["trace"])}


def checkpoint_file(out: Path, cell: str, seed: int) -> Path:
    return out / "checkpoints" / f"{cell}_{seed}.eqx"


def unfinished(out: Path, cells: list[str], seeds: list[int]) -> list[tuple[str, int]]:
    """The (cell, seed) runs without a result or without a checkpoint. The results are committed and the
    checkpoints are not, so in a fresh clone the study's own command rebuilds the clones that the fine-tuning
    study needs (and writes their results again: `git diff` then shows whether they came out the same)."""
    return [(c, s) for c in cells for s in seeds
            if not run_file(out, c, s).exists() or not checkpoint_file(out, c, s).exists()]


def run_one(cell: str, seed: int, args: argparse.Namespace) -> dict:
    """BC of one (cell, seed) and its evaluations; the result is also written to OUT/runs/CELL_SEED.json."""
    import jax

    from rtrrl.checkpoint import save_model
    from rtrrl.envs.carracing import trajectory_point
    from rtrrl.stages import bc_config, model_spec, selection_score
    from rtrrl.train.bc import train_bc
    from rtrrl.train.closed_loop import evaluate

    started = time.perf_counter()
    task, params = TASKS[DEFAULT_TASK], args.params
    episodes = task.load_demos(args.out / "demos")
    spec = model_spec(params.model, task, cell, episodes[0][0].shape[1:])
    key_model, key_train = jax.random.split(jax.random.PRNGKey(seed))
    score, select_env = selection_score(params, task, spec)
    model, history = train_bc(spec.build(key_model), spec.policy, episodes, bc_config(params, task),
                              key=key_train, score=score)
    if select_env is not None:
        select_env.close()
    trained = time.perf_counter()
    save_model(checkpoint_file(args.out, cell, seed), spec, model, {"stage": "clone_study", "seed": seed,
                                                                   "history": history})
    env = task.make_env(params)
    common = dict(encode=model.encode, record=trajectory_point)
    mode = evaluate(env, model.actor, spec.policy, args.tracks, **common)
    sampled = evaluate(env, model.actor, spec.policy, args.tracks, sample_key=jax.random.PRNGKey(1000 + seed), **common)
    env.close()
    result = {"cell": cell, "seed": seed, "history": history, "demo_sigma": demo_sigma(model, spec.policy, episodes),
              "mode": [episode_row(r) for r in mode], "sampled": [episode_row(r) for r in sampled],
              "bc_seconds": trained - started, "eval_seconds": time.perf_counter() - trained}
    return save_run(args.out, result)


def summarise(runs: list[dict], cells: list[str]) -> tuple[dict, str]:
    """Per cell and policy (mode, sampled): the study's table as JSON and as Markdown."""
    summary, lines = {}, [
        "| cell | policy | modified return | standard return | tracks finished per seed | off-road | speed | "
        "σ (steer, gas, brake) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells:
        mine = [r for r in runs if r["cell"] == cell]
        if not mine:
            continue
        for policy in ("mode", "sampled"):
            eps = [e for r in mine for e in r[policy]]
            finished = [sum(e["lap_finished"] for e in r[policy]) for r in mine]
            row = {
                "seeds": sorted(r["seed"] for r in mine),
                "median_return": float(np.median([e["return"] for e in eps])),
                "median_return_standard": float(np.median([e["return_standard"] for e in eps])),
                "iqr_return": np.percentile([e["return"] for e in eps], [25, 75]).tolist(),
                "iqr_return_standard": np.percentile([e["return_standard"] for e in eps], [25, 75]).tolist(),
                "median_tracks_finished": float(np.median(finished)),
                "off_road_fraction": float(np.median([e["off_road_fraction"] for e in eps])),
                "mean_speed": float(np.median([e["mean_speed"] for e in eps])),
                "sigma": np.median([e["sigma"] for e in eps], axis=0).tolist(),
            }
            summary[f"{cell}/{policy}"] = row
            lines.append(
                f"| {cell} | {policy} | {quartiles([e['return'] for e in eps])} | "
                f"{quartiles([e['return_standard'] for e in eps])} | {row['median_tracks_finished']:.0f} of "
                f"{len(mine[0][policy])} | {row['off_road_fraction']:.2f} | {row['mean_speed']:.1f} | "
                + ", ".join(f"{s:.2f}" for s in row["sigma"]) + " |"
            )
        sigma = np.median([r["demo_sigma"] for r in mine], axis=0)
        summary[f"{cell}/demo_sigma"] = sigma.tolist()
        summary[f"{cell}/val_nll"] = float(np.median([r["history"][-1]["val_nll"] for r in mine]))
    return summary, "\n".join(lines)


def rescored_lines(runs: list[dict], cells: list[str], k: float) -> tuple[dict, list[str]]:
    """The mode's median modified return had the penalty scale been k' instead of k, from the same episodes
    (`study_folder.medians_at_scales`)."""
    summary, scales = {}, penalty_scales(k)
    lines = ["", f"The mode's median modified return at other penalty scales (the same episodes; k = {k} above):", "",
             "| cell | " + " | ".join(f"k = {kk}" for kk in scales) + " |", "|---|" + "---|" * len(scales)]
    for cell in cells:
        eps = [e for r in runs if r["cell"] == cell for e in r["mode"]]
        if not eps:
            continue
        medians = medians_at_scales(eps, k)
        summary[f"{cell}/mode_median_return_at_k"] = {str(kk): v for kk, v in medians.items()}
        lines.append(f"| {cell} | " + " | ".join(f"{v:.1f}" for v in medians.values()) + " |")
    return summary, lines


#: The study's own arguments (the others set params keys).
OWN_ARGUMENTS = ("cells", "seeds", "out", "tracks", "demo_episodes", "demo_frames", "driver_seed", "jobs")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=["ctrnn", "lru", "lrcssm"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", type=Path, required=True,
                        help="the study's folder, e.g. experiments/studies/archive/DATE_QUESTION (resumable)")
    parser.add_argument("--tracks", type=int, nargs="+", default=list(EVAL_SEEDS), help="evaluation track seeds")
    parser.add_argument("--demo-episodes", type=int, default=3)
    parser.add_argument("--demo-frames", type=int, default=1000)
    parser.add_argument("--driver-seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2, help="(cell, seed) runs side by side, one core each")
    add_params_arguments(parser)
    return parser


def parse_args(argv=None) -> argparse.Namespace:
    """The arguments, with `params`: the paper profile (or --params) with the flags' keys set, and `flags`."""
    parser = build_parser()
    flags = add_pretrain_arguments(parser) + add_groups(parser, {"CarRacing": [PENALTY_K_FLAG]})
    args = parser.parse_args(argv)
    args.params, args.flags = params_from_args(parser, args, flags, TASKS[DEFAULT_TASK]), flags
    return args


def main(argv=None):
    args = parse_args(argv)

    started = time.perf_counter()
    check_resumable(args.out, study_settings(args))
    if not (args.out / "demos").exists():
        record_demos(args.out / "demos", args.demo_episodes, args.demo_frames, args.driver_seed)
    missing = unfinished(args.out, args.cells, args.seeds)
    from tqdm import tqdm

    with pinned_pool(args.jobs) as pool:  # every worker pinned: results must not depend on the core count
        futures = [pool.submit(run_one, cell, seed, args) for cell, seed in missing]
        for future in tqdm(futures, desc="clone study", unit="run"):
            r = future.result()
            tqdm.write(f"{r['cell']} seed {r['seed']}: mode " + ", ".join(f"{e['return']:.1f}" for e in r["mode"])
                       + "; sampled " + ", ".join(f"{e['return']:.1f}" for e in r["sampled"])
                       + f" (BC {r['bc_seconds']:.0f} s, eval {r['eval_seconds']:.0f} s)")
    runs = load_runs(args.out, args.cells, args.seeds)
    summary, table = summarise(runs, args.cells)
    if args.params.env.penalty_k > 0:
        rescored, lines = rescored_lines(runs, args.cells, args.params.env.penalty_k)
        summary, table = summary | rescored, "\n".join([table, *lines])
    wall = time.perf_counter() - started
    summary["settings"] = settings(args)
    summary["wall_seconds_this_invocation"] = wall
    (args.out / "clone_study.json").write_text(json.dumps(summary, indent=1))
    (args.out / "clone_study.md").write_text(table + "\n")
    print(table)
    print(f"wall time {wall / 60:.1f} min ({len(missing)} runs, {args.jobs} jobs)")


if __name__ == "__main__":
    main()
