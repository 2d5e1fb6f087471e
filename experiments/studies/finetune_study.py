"""Fine-tuning study (a benchmark command, not a test): every clone of the clone study fine-tuned on CarRacing
with one recipe, and the table of the evaluation before → after per cell, beside the paper's.

    python experiments/studies/finetune_study.py --profile capped_shaped \\
        --out experiments/studies/archive/2026-12-18_capped-shaped-recipe
    python experiments/studies/finetune_study.py --algo ppo --profile capped_shaped --out ...      # the PPO baseline
    python experiments/studies/finetune_study.py --shift --profile capped_shaped --out ...        # the shift experiment

Per (cell, seed): the clone `CHECKPOINTS/CELL_SEED.eqx` (made by experiments/studies/clone_study.py) is evaluated with
the mode action on the evaluation tracks, fine-tuned for the profile's laps (RTRRL, or PPO with --algo ppo),
and evaluated again. With --shift the run is the shift experiment instead: RTRRL for shift.laps laps with the
steering offset δ_s from total step N_s on (params shift.*), the clone evaluated without and with the shift, the
fine-tuned actor with it. A run that diverges (`RunDiverged`) is recorded as such, without an evaluation
after, and the table counts it. Each run's result is OUT/runs/CELL_SEED.json, so a killed study resumes where it
stopped (under the same recipe, stored in OUT/settings.json, and on the same clones, whose weights digest each run
file keeps: anything else is refused). OUT/finetune_study.md
and .json hold the table: per cell, median [IQR] over seeds × tracks before and after, the change of the
median, the paired change (median over episodes of after − before) and how many episodes rose, how many seeds'
medians rose, and the paper's mean ± std after fine-tuning; then the medians rescored at other penalty scales,
and per run the laps before the actor learns (the clone's samples on its fine-tuning track) beside its paired
change, with Spearman's ρ over the runs; for --shift, per cell the
median over seeds of the last un-shifted lap, the first and the best fully shifted lap, how many seeds recovered
(best ≥ 90 % of the last un-shifted lap) and the evaluations, beside the paper's. OUT/finetune_study.png plots the
evaluations (boxes per cell) and the return per lap (median over seeds ± std).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.common import exit_unless_clones, pinned_pool, study_params
from experiments.profiles import add_profile_argument
from experiments.studies.study_folder import (
    OURS_AND_AUTHORS,
    check_clone,
    check_resumable,
    load_runs,
    medians_at_scales,
    penalty_scales,
    quartiles,
    run_file,
    save_run,
    todo,
)
from rtrrl.cells import CELLS
from rtrrl.cli import add_params_arguments
from rtrrl.comparison import paired_change
from rtrrl.config import Params, params_to_dict
from rtrrl.envs.carracing import rescored_return
from rtrrl.paper import CARRACING_AFTER_FINETUNING, CARRACING_SHIFT
from rtrrl.recovery import recovered, shift_milestones
from rtrrl.tasks import DEFAULT_TASK, TASKS


def run_one(cell: str, seed: int, clone: str, args: argparse.Namespace) -> dict:
    """Evaluate the clone, fine-tune it, evaluate the result (--shift: the evaluations "before_shifted" and
    "after" under the shift), `clone` the checkpoint's weights digest; written to OUT/runs/CELL_SEED.json."""
    from rtrrl.stages import run_evaluate, run_finetune
    from rtrrl.train.lap_run import RunDiverged

    task, params = TASKS[DEFAULT_TASK], args.params
    checkpoint = args.checkpoints / f"{cell}_{seed}.eqx"
    shifted = (task.setting(params, "shift_delta"), 0) if args.shift else None  # shifted from the first step
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        def evaluation(name: str, model: Path, shift=None) -> list[dict]:
            return run_evaluate(params, task, cell, seed, checkpoint=model, out=Path(folder) / f"{name}.json",
                                shift=shift)["episodes"]

        row = {"cell": cell, "seed": seed, "clone": clone, "before": evaluation("before", checkpoint)}
        if args.shift:
            row["before_shifted"] = evaluation("before_shifted", checkpoint, shifted)
        stage = "shift" if args.shift else "ppo" if args.algo == "ppo" else "finetune"
        try:
            result = run_finetune(params, task, cell, seed, stage=stage, checkpoint=checkpoint,
                                  out=Path(folder) / "run", progress=False, noise_seed=seed + args.noise_seed_offset)
        except RunDiverged as err:  # a result of the recipe: recorded, not evaluated, not retried
            return save_run(args.out, {**row, "diverged": str(err), "seconds": time.perf_counter() - started})
        row["after"] = evaluation("after", Path(folder) / "run" / "actor.eqx", shifted)
    return save_run(args.out, {**row, "laps": result["laps"], "seconds": time.perf_counter() - started})


def diverged_note(runs: list[dict]) -> str:
    """' (N diverged)' where runs of the recipe diverged (they have no evaluation after), else ''."""
    n = sum("diverged" in r for r in runs)
    return f" ({n} diverged)" if n else ""


def summarise(runs: list[dict], cells: list[str], algo: str) -> tuple[dict, str]:
    """Per cell: before and after (median, IQR over seeds × tracks), Δ median, the paired Δ (median over the
    episodes of after − before on the same clone and track, and how many rose: far less noisy than the Δ of two
    medians of clones that differ by hundreds), seeds improved; JSON and Markdown."""
    summary, lines = {}, [
        "| cell | before (mode) | after | Δ median | paired Δ (episodes that rose) | seeds whose median rose "
        "| speed before → after | paper after (mean ± std) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells:
        everything = [r for r in runs if r["cell"] == cell]
        mine = [r for r in everything if "diverged" not in r]  # the runs with an evaluation after
        mean, std = CARRACING_AFTER_FINETUNING[algo.upper()][cell]
        if everything and not mine:
            summary[cell] = {"seeds_diverged": sorted(r["seed"] for r in everything)}
            lines.append(f"| {cell} | {quartiles([e['return'] for r in everything for e in r['before']])} | every run "
                         f"diverged | | | 0 of 0{diverged_note(everything)} | | {mean:.1f} ± {std:.1f} |")
        if not mine:
            continue
        returns = {when: [e["return"] for r in mine for e in r[when]] for when in ("before", "after")}
        speed = {when: float(np.median([e["mean_speed"] for r in mine for e in r[when]]))
                 for when in ("before", "after")}
        rose = sum(np.median([e["return"] for e in r["after"]]) > np.median([e["return"] for e in r["before"]])
                   for r in mine)
        paired, rose_episodes = paired_change(*([e["return"] for r in mine for e in r[when]]
                                                for when in ("before", "after")))
        diverged = diverged_note(everything)
        delta = float(np.median(returns["after"]) - np.median(returns["before"]))
        summary[cell] = {"seeds": sorted(r["seed"] for r in mine), "median_before": float(np.median(returns["before"])),
                         "median_after": float(np.median(returns["after"])), "delta_median": delta,
                         "delta_paired_median": paired, "episodes_improved": rose_episodes, "seeds_improved": int(rose),
                         "speed_before": speed["before"], "speed_after": speed["after"],
                         "seeds_diverged": sorted(r["seed"] for r in everything if "diverged" in r),
                         "returns_before": returns["before"], "returns_after": returns["after"]}
        lines.append(f"| {cell} | {quartiles(returns['before'])} | {quartiles(returns['after'])} | {delta:+.1f} | "
                     f"{paired:+.1f} ({rose_episodes} of {len(returns['after'])}) | {rose} of {len(mine)}{diverged} | "
                     f"{speed['before']:.0f} → {speed['after']:.0f} | {mean:.1f} ± {std:.1f} |")
    return summary, "\n".join(lines)


def rescored_lines(runs: list[dict], cells: list[str], k: float) -> tuple[dict, list[str]]:
    """Per cell, the median before → after had the penalty scale been k' instead of the study's k, from the same
    episodes (`study_folder.medians_at_scales`); diverged runs are left out. ({cell: {k': {before, after}}}, lines)."""
    scales, summary = penalty_scales(k), {}
    lines = ["", f"Median before → after at other penalty scales (the same episodes; k = {k} above):", "",
             "| cell | " + " | ".join(f"k = {kk}" for kk in scales) + " |", "|---|" + "---|" * len(scales)]
    for cell in cells:
        mine = [r for r in runs if r["cell"] == cell and "diverged" not in r]
        if not mine:
            continue
        at = {when: medians_at_scales([e for r in mine for e in r[when]], k) for when in ("before", "after")}
        summary[cell] = {str(kk): {when: at[when][kk] for when in at} for kk in scales}
        lines.append(f"| {cell} | " + " | ".join(f"{at['before'][kk]:.1f} → {at['after'][kk]:.1f}" for kk in scales)
                     + " |")
    return summary, lines


def lap_returns(run: dict, k: float, k_other: float) -> np.ndarray | None:
    """(laps, episodes): the mode's evaluation after each lap (params `env.eval_every_lap`), rescored from the study's
    k to `k_other`; None for a run whose laps were not evaluated (or were, before the standard returns were kept)."""
    laps = run.get("laps") or []
    if not laps or any("eval_return_standard" not in lap for lap in laps):
        return None
    return np.array([rescored_return(np.asarray(lap["eval_return_standard"]), np.asarray(lap["eval_returns"]), k,
                                     k_other) for lap in laps])


def best_lap(run: dict, k: float, k_other: float) -> list[float] | None:
    """The evaluation episodes of the run's best lap at `k_other`: the lap after which the mode's mean over the
    evaluation tracks was highest, as the authors' trainer reports its best evaluation (chosen on the evaluation
    tracks themselves, so it is an optimistic number); None without per-lap evaluations."""
    per_lap = lap_returns(run, k, k_other)
    return None if per_lap is None else per_lap[int(np.argmax(per_lap.mean(axis=1)))].tolist()


def rescored_episodes(episodes: list[dict], k: float, k_other: float) -> np.ndarray:
    """The episodes' returns (made at k) at `k_other` (`rtrrl.envs.carracing.rescored_return`)."""
    standard, modified = (np.array([e[key] for e in episodes]) for key in ("return_standard", "return"))
    return rescored_return(standard, modified, k, k_other)


def scripted_reference(params: Params, out: Path) -> dict[str, list[dict]]:
    """The scripted demonstrator (the average human of the demonstrations, `demos.driver_seed`) and the scripted
    expert on the evaluation tracks, one `lap_steps` episode each (`rtrrl.envs.drivers.drive`, our reward at
    `env.penalty_k`); kept in OUT/scripted_drivers.json, so a study drives them once."""
    from rtrrl.envs.carracing import make_carracing
    from rtrrl.envs.drivers import DRIVERS, drive

    path = out / "scripted_drivers.json"
    if path.exists():
        return json.loads(path.read_text())
    e = params.env
    env = make_carracing(e.penalty_k, renderer=e.renderer, max_episode_steps=e.lap_steps)
    rows = {name: [drive(env, DRIVERS[name](params.demos.driver_seed), track, frames=e.lap_steps)
                   for track in e.eval_tracks] for name in ("average-human", "expert")}
    env.close()
    path.write_text(json.dumps(rows, indent=1))
    return rows


def reporting_lines(runs: list[dict], cells: list[str], k: float, algo: str, drivers: dict) -> tuple[dict, list[str]]:
    """The table at ours and the authors' penalty scale (`OURS_AND_AUTHORS`, rescored from the same episodes): per
    cell and k', the clone, the mode after lap 10 (the last lap) and after the best lap (`best_lap`), the paired
    changes, the paper's numbers; then the scripted demonstrator and expert at the same k'. Diverged runs are left
    out; "—" where the runs' laps were not evaluated."""
    mean_sd = lambda cell: "{:.1f} ± {:.1f}".format(*CARRACING_AFTER_FINETUNING[algo.upper()][cell])
    lines = ["", "Ours (k = 0.1) and the authors' effective scale (k = 0.2: their code counts k = 0.1 twice), lap 10 "
             "and the best lap (the authors report their best evaluation), from the same episodes:", "",
             "| cell | k | before (mode) | lap 10 | best lap | paired Δ, lap 10 (rose) | paired Δ, best lap (rose) "
             "| paper after (mean ± std) |", "|---|---|---|---|---|---|---|---|"]
    summary = {}
    for cell in cells:
        mine = [r for r in runs if r["cell"] == cell and "diverged" not in r]
        if not mine:
            continue
        for kk in OURS_AND_AUTHORS:
            before, after = (np.concatenate([rescored_episodes(r[when], k, kk) for r in mine])
                             for when in ("before", "after"))
            bests = [best_lap(r, k, kk) for r in mine]
            best = None if any(b is None for b in bests) else np.concatenate(bests)
            paired, rose = paired_change(before, after)
            row = {"median_before": float(np.median(before)), "median_lap_10": float(np.median(after)),
                   "delta_paired_lap_10": paired, "episodes_improved_lap_10": rose}
            cells_best = ["—", "—"]
            if best is not None:
                paired_best, rose_best = paired_change(before, best)
                row |= {"median_best_lap": float(np.median(best)), "delta_paired_best_lap": paired_best,
                        "episodes_improved_best_lap": rose_best}
                cells_best = [quartiles(best), f"{paired_best:+.1f} ({rose_best} of {len(best)})"]
            summary.setdefault(cell, {})[str(kk)] = row
            lines.append(f"| {cell} | {kk:g} | {quartiles(before)} | {quartiles(after)} | {cells_best[0]} | "
                         f"{paired:+.1f} ({rose} of {len(after)}) | {cells_best[1]} | {mean_sd(cell)} |")
    for name, label in (("average-human", "the demonstrator"), ("expert", "the scripted expert")):
        for kk in OURS_AND_AUTHORS:
            returns = rescored_episodes(drivers[name], k, kk)
            summary.setdefault(name, {})[str(kk)] = float(np.median(returns))
            lines.append(f"| {label} | {kk:g} | | {np.median(returns):.1f} ("
                         + " / ".join(f"{x:.0f}" for x in returns) + ") | | | | |")
    return summary, lines


def driving_lines(runs: list[dict], cells: list[str]) -> tuple[dict, list[str]]:
    """What the policy does, before → after (the mode's evaluation episodes, median over seeds × tracks): speed,
    distance from the centreline, time off the road, the model's σ per action dimension (steer, gas, brake); the
    behaviour policy's mean σ in the last lap (capped by `finetune.sigma_max`); and the critic's mean TD error over
    the laps in which the actor learned (its sign is the direction of the reparameterised score's drift)."""
    lines = ["", "What the mode does, before → after (median over the evaluation episodes), the behaviour "
             "policy's σ in the last fine-tuning lap, and the mean TD error of the laps the actor learned in "
             "(median over the runs):", "",
             "| cell | speed | centreline distance | off road | model σ (steer, gas, brake) | behaviour σ, last lap "
             "| mean δ |", "|---|---|---|---|---|---|---|"]
    summary = {}
    for cell in cells:
        mine = [r for r in runs if r["cell"] == cell and "after" in r]
        if not mine:
            continue
        episodes = {when: [e for r in mine for e in r[when]] for when in ("before", "after")}
        behaviour = [float(np.median([r["laps"][-1].get(f"mean_sigma_{i}", np.nan) for r in mine])) for i in range(3)]
        per_run = [[lap["mean_td_error"] for lap in r.get("laps", []) if lap.get("mean_lr_actor", 0.0) > 0.0]
                   for r in mine]
        td = float(np.median([np.mean(v) for v in per_run if v])) if any(per_run) else float("nan")
        row = {key: {when: float(np.median([e[key] for e in eps])) for when, eps in episodes.items()}
               for key in ("mean_speed", "mean_centre_distance", "off_road_fraction")}
        sigma = {when: np.median([e["sigma"] for e in eps], axis=0).tolist() for when, eps in episodes.items()}
        row |= {"sigma": sigma, "behaviour_sigma": behaviour, "mean_td_error_learning": td}
        summary[cell] = row
        arrows = [f"{row[key]['before']:{fmt}} → {row[key]['after']:{fmt}}" for key, fmt in
                  (("mean_speed", ".1f"), ("mean_centre_distance", ".2f"), ("off_road_fraction", ".2f"))]
        sigmas = " → ".join(", ".join(f"{x:.2f}" for x in row["sigma"][w]) for w in ("before", "after"))
        lines.append(f"| {cell} | " + " | ".join(arrows) + f" | {sigmas} | " + ", ".join(f"{x:.3f}" for x in behaviour)
                     + f" | {td:+.3f} |")
    return summary, lines


def behaviour_lines(runs: list[dict], params: Params) -> tuple[dict, list[str]]:
    """Does fine-tuning help where the clone's own samples drive? Per run: its fine-tuning track, the mean return
    and off-road fraction of the laps before the actor learns (`first_learning_lap`; lap 0 without a delay),
    and the paired change of its evaluation; Spearman's ρ over the runs between the first and the last."""
    from scipy.stats import spearmanr

    from rtrrl.stages import first_learning_lap

    done = [r for r in runs if "after" in r and r.get("laps")]
    held = max(first_learning_lap(params), 1)
    rows = [{"cell": r["cell"], "seed": r["seed"], "track": TASKS[DEFAULT_TASK].finetune_track(params, r["seed"])(0),
             "held_lap_return": float(np.mean([lap["return"] for lap in r["laps"][:held]])),
             "held_off_road": float(np.mean([lap["off_road_fraction"] for lap in r["laps"][:held]])),
             "delta_paired": paired_change([e["return"] for e in r["before"]], [e["return"] for e in r["after"]])[0]}
            for r in done]
    if len(rows) < 3:
        return {"runs": rows}, []
    rho, p = spearmanr([r["held_lap_return"] for r in rows], [r["delta_paired"] for r in rows])
    lines = ["", f"Where the clone's samples drive (laps 0–{held - 1}, before the actor learns, on the fine-tuning "
             f"track) and what fine-tuning did (paired Δ over the evaluation tracks); Spearman ρ = {rho:.2f} "
             f"(p = {p:.3f}, {len(rows)} runs):", "",
             "| cell | seed | track | laps before learning: return | off road | paired Δ |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['cell']} | {r['seed']} | {r['track']} | {r['held_lap_return']:.1f} | {r['held_off_road']:.2f} | "
              f"{r['delta_paired']:+.1f} |" for r in rows]
    return {"spearman_rho": float(rho), "spearman_p": float(p), "runs": rows}, lines


def summarise_shift(runs: list[dict], cells: list[str]) -> tuple[dict, str]:
    """Per cell: the medians over seeds of `shift_milestones` (lap returns of the sampled policy), how many seeds
    recovered, and the evaluations (median over seeds × tracks) beside the paper's; JSON and Markdown."""
    summary, lines = {}, [
        "| cell | last un-shifted lap | first shifted lap | best shifted lap | seeds recovered | eval: clone | "
        "clone, shifted | fine-tuned, shifted | paired Δ, fine-tuned vs clone, shifted (rose) | paper: clone | "
        "paper: clone, shifted | paper: fine-tuned, shifted |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cell in cells:
        found = [(r, m) for r in runs if r["cell"] == cell and "diverged" not in r
                 and (m := shift_milestones(r["laps"])) is not None]
        if not found:
            continue
        laps = {k: float(np.median([m[k] for _, m in found])) for k in found[0][1]}
        evals = {when: [e["return"] for r, _ in found for e in r[when]]
                 for when in ("before", "before_shifted", "after")}
        rose = sum(recovered(m["initial"], m["best_after_shift"]) for _, m in found)
        paired, paired_rose = paired_change(evals["before_shifted"], evals["after"])
        summary[cell] = {**laps, "seeds": [r["seed"] for r, _ in found], "seeds_recovered": int(rose),
                         "per_seed": [{"seed": r["seed"], **m} for r, m in found], "evaluations": evals,
                         "delta_paired_shifted": paired, "episodes_improved_shifted": paired_rose}
        lines.append(f"| {cell} | {laps['initial']:.1f} | {laps['first_after_shift']:.1f} | "
                     f"{laps['best_after_shift']:.1f} | {rose} of {len(found)}"
                     f"{diverged_note([r for r in runs if r['cell'] == cell])} | "
                     + " | ".join(quartiles(evals[w]) for w in evals)
                     + f" | {paired:+.1f} ({paired_rose} of {len(evals['after'])}) | "
                     + " | ".join(f"{m:.1f} ± {sd:.1f}" for m, sd in CARRACING_SHIFT[cell]) + " |")
    return summary, "\n".join(lines)


def figure(runs: list[dict], cells: list[str], shift: bool, title: str, path: Path):
    """The paper's two plots of a study: the evaluation returns per cell (boxes: before and after; --shift: the
    clone, the clone shifted, the fine-tuned actor shifted) and the sampled policy's return per lap (median over
    seeds ± std; --shift: the first shifted lap marked). Diverged runs are left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rtrrl.plots import band_plot, grouped_boxplot

    done = [r for r in runs if "diverged" not in r]
    episodes = lambda when: {c: [e["return"] for r in done if r["cell"] == c for e in r[when]] for c in cells}
    names = (("clone", "before"), ("shifted", "before_shifted"), ("tuned", "after")) if shift else \
        (("before", "before"), ("after", "after"))
    fig, (boxes, laps) = plt.subplots(1, 2, figsize=(11, 3.8), width_ratios=(3, 2))
    grouped_boxplot(boxes, cells, [(name, episodes(when)) for name, when in names])
    boxes.tick_params(axis="x", labelsize="small")
    boxes.set(ylabel="modified return (evaluation, mode)", title=title)
    for cell in cells:
        curves = [np.array([lap["return"] for lap in r["laps"]]) for r in done if r["cell"] == cell]
        if curves:
            band_plot(laps, curves, cell, marker=".")
        evaluated = [[np.mean(lap["eval_returns"]) for lap in r["laps"]] for r in done if r["cell"] == cell
                     and all("eval_returns" in lap for lap in r["laps"])]
        if evaluated and not shift:  # the mode on the evaluation tracks after each lap, median over the seeds
            per_lap = np.median(evaluated, axis=0)
            laps.plot(np.arange(len(per_lap)), per_lap, linestyle="--", label=f"{cell}, mode (evaluation)")
    shifted = [i for r in done for i, lap in enumerate(r["laps"]) if lap.get("steering_shifted", 0) >= lap["steps"]]
    if shifted:
        laps.axvline(min(shifted), color="grey", linestyle="--", label="first shifted lap")
    laps.set(xlabel="fine-tuning lap", ylabel="return per lap (sampled)", title="Fine-tuning laps")
    laps.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=["ctrnn", "lru", "lrcssm"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--checkpoints", type=Path,
                        default=Path("experiments/studies/archive/2026-12-15_clones-selected-by-driving/checkpoints"),
                        help="the clones, CELL_SEED.eqx (experiments/studies/clone_study.py)")
    add_profile_argument(parser)
    parser.add_argument("--algo", choices=["rtrrl", "ppo"], default="rtrrl")
    parser.add_argument("--shift", action="store_true",
                        help="the shift experiment: RTRRL for shift.laps laps, the steering offset shift.delta from "
                             "total step shift.after_steps on; the clone evaluated with and without it, the result "
                             "with it")
    parser.add_argument("--noise-seed-offset", type=int, default=0,
                        help="the action noise and critic initialisation of clone seed s from seed s + N (same clone, "
                             "same track): with N > 0 a replicate of the same recipe, to measure the noise floor")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--jobs", type=int, default=2, help="(cell, seed) runs side by side, one core each")
    parser.add_argument("--eval-every-lap", action="store_true",
                        help="also evaluate the mode after every lap (laps.jsonl's eval_returns; ≈ 3 episodes per "
                             "lap); off without this flag, whatever the profile's env.eval_every_lap")
    add_params_arguments(parser)
    return parser


def parse_args(argv=None) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.shift and args.algo != "rtrrl":
        parser.error("--shift runs RTRRL (the paper's shift experiment); leave out --algo")
    if args.eval_every_lap and args.algo != "rtrrl":
        parser.error("--eval-every-lap: PPO is evaluated after its laps only (the paper's PPO table); leave it out")
    args.params = study_params(parser, args, eval_every_lap=args.eval_every_lap)
    exit_unless_clones(parser, args.checkpoints, args.cells, args.seeds)
    return args


def main(argv=None):
    args = parse_args(argv)
    started = time.perf_counter()
    recipe = {"algo": args.algo, **({"shift": True} if args.shift else {}),
              **({"noise_seed_offset": args.noise_seed_offset} if args.noise_seed_offset else {}),
              "params": params_to_dict(args.params)}
    check_resumable(args.out, recipe, defaults={"params": params_to_dict(Params())})  # older studies lack new keys
    clones = {(cell, seed): check_clone(run_file(args.out, cell, seed), args.checkpoints / f"{cell}_{seed}.eqx")
              for cell in args.cells for seed in args.seeds}
    missing = todo(args.out, args.cells, args.seeds)
    with pinned_pool(args.jobs) as pool:
        futures = [pool.submit(run_one, cell, seed, clones[cell, seed], args) for cell, seed in missing]
        for future in tqdm(futures, desc="fine-tuning study", unit="run"):
            r = future.result()
            after = "diverged" if "diverged" in r else ", ".join(f"{e['return']:.0f}" for e in r["after"])
            tqdm.write(f"{r['cell']} seed {r['seed']}: " + ", ".join(f"{e['return']:.0f}" for e in r["before"]) + " → "
                       + after + f" ({r['seconds']:.0f} s)")
    runs = load_runs(args.out, args.cells, args.seeds)
    summary, table = summarise_shift(runs, args.cells) if args.shift else summarise(runs, args.cells, args.algo)
    k = args.params.env.penalty_k
    if not args.shift and k > 0:
        rescored, lines = rescored_lines(runs, args.cells, k)
        for cell, medians in rescored.items():
            summary[cell]["median_at_k"] = medians
        table = "\n".join([table, *lines])
    if not args.shift and k > 0:
        drivers = scripted_reference(args.params, args.out)
        summary["reporting"], lines = reporting_lines(runs, args.cells, k, args.algo, drivers)
        summary["driving"], more = driving_lines(runs, args.cells)
        table = "\n".join([table, *lines, *more])
    if not args.shift and args.algo == "rtrrl":
        summary["behaviour"], lines = behaviour_lines(runs, args.params)
        table = "\n".join([table, *lines])
    wall = time.perf_counter() - started
    (args.out / "finetune_study.json").write_text(json.dumps({**summary, "wall_seconds_this_invocation": wall},
                                                             indent=1))
    (args.out / "finetune_study.md").write_text(table + "\n")
    figure(runs, args.cells, args.shift, f"{'shift, ' if args.shift else ''}{args.algo}: {args.out.name}",
           args.out / "finetune_study.png")
    print(table)
    print(f"wall time {wall / 60:.1f} min ({len(missing)} runs, {args.jobs} jobs)")


if __name__ == "__main__":
    main()
