"""Regenerate the paper's figures and tables from the pipeline's outputs (PNG files, reports/report.md and the
same page as reports/report.html, which opens in a browser).

    python reports/make_report.py [--params params.yaml] [--out reports]

Reads metrics/, runs/, checkpoints/ and the demonstrations of both tasks (CarRacing: reports/carracing/,
LineTracking: reports/linetracking/, with lap tables segmented from the MCAP run logs); every number in the
page comes from files that the pipeline's stages wrote, and each stage's MLflow child run has the same numbers.

From an export of a run's results (`reports/export_results.py`, no checkpoints, demonstrations or MCAP logs),
run it inside the export's folder, which has the workspace's layout:

    cd FOLDER && python REPO/reports/make_report.py

The lap tables then come from the exported `laps_from_log.json` beside each log, and the autoencoder figures,
which need a checkpoint and demonstrations, stay as exported; the rest is made again, the same.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from reports.centreline_table import centreline_lines, trajectory_files  # noqa: E402
from reports.hyperparameters import hyperparameter_lines  # noqa: E402
from rtrrl.autoencoder import pooled  # noqa: E402
from rtrrl.checkpoint import load_model  # noqa: E402
from rtrrl.config import ConfigError, load_params  # noqa: E402
from rtrrl.logs.laps import Lap, segment_laps  # noqa: E402
from rtrrl.logs.reader import RunLogError, read_run_log  # noqa: E402
from rtrrl.paper import CARRACING_AFTER_FINETUNING, CARRACING_SHIFT  # noqa: E402
from rtrrl.plots import band_plot, grouped_boxplot  # noqa: E402
from rtrrl.recovery import recovered, shift_milestones  # noqa: E402
from rtrrl.tasks import TASKS, Task  # noqa: E402


@dataclass(frozen=True)
class Section:
    """One task's part of the report: the task (its outputs' paths and labels), its cells and seeds."""

    task: Task
    cells: list
    seeds: list

    @property
    def name(self) -> str:
        return self.task.name

    @property
    def title(self) -> str:
        return self.task.labels.title

    def laps(self, stage: str, cell: str, seed: int) -> list[dict]:
        return read_laps(self.task.outputs.run(stage, cell, seed) / "laps.jsonl")

    def metrics(self, stage: str, cell: str, seed: int):
        return read_json(self.task.outputs.metrics(stage, cell, seed))

    @property
    def shown(self) -> tuple[str, int]:
        """The (cell, seed) whose evaluation trajectories the report draws: the last cell, the first seed."""
        return self.cells[-1], self.seeds[0]


def sections_of(p) -> list[Section]:
    """One section per task, in the order of `TASKS` (CarRacing, LineTracking)."""
    return [Section(task, task.setting(p, "cells"), p.seeds) for task in TASKS.values()]


def read_json(path: Path):
    return json.loads(Path(path).read_text()) if Path(path).exists() else None


def read_laps(path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines()] if Path(path).exists() else []


def figure_pretraining(t: Section, out: Path):
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for cell in t.cells:
        curves = [np.array([r["val_loss"] for r in t.metrics("pretrain", cell, s) or [] if "val_loss" in r])
                  for s in t.seeds]
        curves = [c for c in curves if len(c)]
        if curves:
            band_plot(ax, curves, cell)
    ax.set(xlabel="epoch", ylabel="validation loss", title=f"Behaviour cloning ({t.title})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pretrain_val_loss.png", dpi=120)
    plt.close(fig)


def eval_values(t: Section, model: str, key: str = "return") -> dict[str, list[float]]:
    """Per cell: `key` of every evaluation episode (track or lap) of every seed."""
    empty = {"episodes": []}
    return {cell: [e[key] for s in t.seeds for e in (t.metrics(f"eval_{model}", cell, s) or empty)["episodes"]]
            for cell in t.cells}


def figure_eval(t: Section, out: Path):
    before, after = eval_values(t, "pretrained"), eval_values(t, "finetuned")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    grouped_boxplot(ax, t.cells, [("pre", before), ("fine", after)])
    ax.set(ylabel=t.task.labels.eval_return, title=f"Before / after RTRRL fine-tuning ({t.title})")
    fig.tight_layout()
    fig.savefig(out / "eval_boxplot.png", dpi=120)
    plt.close(fig)
    return before, after


def plot_per_lap(ax, t: Section, stage: str, key: str) -> bool:
    """Per cell, the median over seeds of lap summary `key` with a ±std band; whether any lap had it."""
    drawn = False
    for cell in t.cells:
        curves = [np.array([lap.get(key, np.nan) for lap in t.laps(stage, cell, s)]) for s in t.seeds]
        curves = [c for c in curves if len(c) and not np.all(np.isnan(c))]
        if curves:
            band_plot(ax, curves, cell)
            drawn = True
    return drawn


def figure_finetune(t: Section, out: Path, stage: str, title: str, key: str = "return",
                    ylabel="cumulative reward per lap"):
    fig, ax = plt.subplots(figsize=(5, 3.5))
    plot_per_lap(ax, t, stage, key)
    ax.set(xlabel="lap", ylabel=ylabel, title=title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / f"{stage}_{'laps' if key == 'return' else key}.png", dpi=120)
    plt.close(fig)


def figure_eval_per_lap(t: Section, out: Path, stage: str, title: str) -> bool:
    """The paper's line plot: per cell, the median evaluation return (mode, every evaluation track of every
    seed) before fine-tuning (lap 0: the pretrained model's evaluation) and after each lap, with a ±std band.
    Needs the laps' `eval_returns` (`env.eval_every_lap`); whether it drew anything."""
    fig, ax = plt.subplots(figsize=(5, 3.5))
    drawn = False
    for cell in t.cells:
        per_seed = []
        for s in t.seeds:
            laps = [lap["eval_returns"] for lap in t.laps(stage, cell, s) if "eval_returns" in lap]
            before = [e["return"] for e in (t.metrics("eval_pretrained", cell, s) or {"episodes": []})["episodes"]]
            if laps and len(before) == len(laps[0]):
                per_seed.append(np.array([before, *laps]))  # (laps + 1, episodes)
        if not per_seed:
            continue
        n = min(len(r) for r in per_seed)
        values = np.concatenate([r[:n] for r in per_seed], axis=1)  # (laps + 1, seeds × episodes)
        median, std = np.median(values, axis=1), values.std(axis=1)
        ax.plot(np.arange(n), median, marker=".", label=cell)
        ax.fill_between(np.arange(n), median - std, median + std, alpha=0.25)
        drawn = True
    ax.set(xlabel="fine-tuning laps", ylabel=f"median {t.task.labels.eval_return}", title=title)
    if drawn:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / f"{stage}_eval_laps.png", dpi=120)
    plt.close(fig)
    return drawn


#: Per-lap diagnostics of a fine-tuning run (laps.jsonl keys) and their panel titles.
DIAGNOSTICS = (("mean_abs_td_error", "mean |δ|"), ("mean_value", "critic: mean v̂"),
               ("discounted_return", "discounted return G (lap start)"), ("mean_speed", "speed"),
               ("off_road_fraction", "fraction of steps off the road"), ("mean_param_distance", "‖θ_A − θ_pre‖"),
               ("mean_skipped", "skipped updates (fraction)"))


def figure_diagnostics(t: Section, out: Path, stage: str = "finetune"):
    """What the learner sees and does per lap: TD error, critic vs return, speed, off-road, distance from the
    clone, skipped updates and σ per action dimension (medians over seeds, ±std)."""
    panels = DIAGNOSTICS + tuple((f"mean_sigma_{i}", f"σ {name}") for i, name in enumerate(t.task.action_names))
    fig, axes = plt.subplots(2, (len(panels) + 1) // 2, figsize=(3.2 * ((len(panels) + 1) // 2), 5.6))
    for ax, (key, title) in zip(axes.flat, panels):
        if not plot_per_lap(ax, t, stage, key):
            ax.text(0.5, 0.5, "not logged", ha="center", va="center", transform=ax.transAxes)
        ax.set(xlabel="lap", title=title)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / f"{stage}_diagnostics.png", dpi=110)
    plt.close(fig)


def draw_trace(ax, trace: np.ndarray, color, label: str, interventions: bool):
    """One lap: the path, red where it was off (column 2 < 0.5), black crosses at interventions (column 3)."""
    ax.plot(trace[:, 0], trace[:, 1], color=color, lw=1, label=label)
    off = trace[:, 2] < 0.5
    ax.scatter(trace[off, 0], trace[off, 1], color="red", s=3)
    if interventions:
        hit = trace[:, 3] > 0.5
        ax.scatter(trace[hit, 0], trace[hit, 1], color="black", marker="x", s=30, zorder=3)


def trajectory_run(t: Section) -> tuple[str, int] | None:
    """(cell, seed) of the fine-tuning run whose laps `figure_trajectories` draws: the initially poorest run of the
    last cell (the paper: "an originally suboptimal policy"); None without a fine-tuning lap."""
    cell = t.cells[-1]
    runs = [(laps[0]["return"], s) for s in t.seeds if (laps := t.laps("finetune", cell, s))]
    return (cell, min(runs)[1]) if runs else None


def figure_trajectories(t: Section, out: Path, laps_shown: int = 5) -> str | None:
    """The first `laps_shown` fine-tuning laps of `trajectory_run`; returns the run folder it drew."""
    if (run := trajectory_run(t)) is None:
        return None
    cell, seed = run
    folder = t.task.outputs.run("finetune", cell, seed)
    with np.load(folder / "laps.npz") as data:
        laps = [data[k] for k in sorted(data.files)][:laps_shown]
    fig, ax = plt.subplots(figsize=(5, 5))
    for i, (trace, color) in enumerate(zip(laps, plt.cm.viridis(np.linspace(0, 1, len(laps))))):
        draw_trace(ax, trace, color, f"lap {i}", "intervention" in t.task.summed_info)
    ax.set(title=f"First {len(laps)} fine-tuning laps ({cell}, seed {seed}); red: {t.task.labels.off_trace}",
           aspect="equal")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "finetune_trajectories.png", dpi=120)
    plt.close(fig)
    return str(folder)


def eval_trajectory_files(t: Section) -> list[Path]:
    """The evaluation trajectories that `figure_eval_trajectories` draws: those of `t.shown` before and after
    fine-tuning; none unless both are there."""
    files = [t.task.outputs.run(f"eval_{model}", *t.shown, ".npz") for model in ("pretrained", "finetuned")]
    return files if all(f.exists() for f in files) else []


def trajectory_data(p) -> list[Path]:
    """Every trajectory file (.npz) that the report reads: CarRacing's for the centreline table, each task's for
    its trajectory figures (reports/export_results.py copies these)."""
    carracing, *_ = sections = sections_of(p)  # the centreline table is CarRacing's (`markdown`)
    files = trajectory_files(carracing)
    for t in sections:
        if run := trajectory_run(t):
            files.append(t.task.outputs.run("finetune", *run) / "laps.npz")
        files += eval_trajectory_files(t)
    return sorted(set(files))


def figure_eval_trajectories(t: Section, out: Path) -> list[str]:
    """The evaluation episodes of `eval_trajectory_files` side by side (interventions marked where the task has
    them); returns the files it drew."""
    if not (files := eval_trajectory_files(t)):
        return []
    cell, seed = t.shown
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5), sharex=True, sharey=True)
    for ax, path, title in zip(axes, files, ("pretrained", "fine-tuned")):
        with np.load(path) as data:
            episodes = [data[k] for k in sorted(data.files)]
        for i, (trace, color) in enumerate(zip(episodes, plt.cm.viridis(np.linspace(0, 1, len(episodes))))):
            draw_trace(ax, trace, color, f"{t.task.labels.episodes[:-1]} {i}", "intervention" in t.task.summed_info)
        ax.set(title=f"{title} ({cell}, seed {seed})", aspect="equal")
        ax.legend(fontsize=6)
    fig.suptitle(f"Evaluation; red: {t.task.labels.off_trace}"
                 + ("; ×: intervention" if "intervention" in t.task.summed_info else ""))
    fig.tight_layout()
    fig.savefig(out / "eval_trajectories.png", dpi=120)
    plt.close(fig)
    return [str(f) for f in files]


def shift_table(t: Section, stage: str = "shift") -> list[dict]:
    """Per cell, medians over seeds of `shift_milestones`: the last un-shifted lap, the first fully shifted lap,
    the best shifted lap."""
    rows = []
    for cell in t.cells:
        per_seed = {s: m for s in t.seeds if (m := shift_milestones(t.laps(stage, cell, s))) is not None}
        if per_seed:
            found = list(per_seed.values())
            rows.append({**{k: float(np.median([m[k] for m in found])) for k in found[0]}, "cell": cell,
                         "seeds": len(found), "per_seed": per_seed})
    return rows


def _shown(image: np.ndarray) -> np.ndarray:
    """An (h, w, 3) image as it is; an (h, w, 2) event image as ON − OFF."""
    return np.clip(image, 0, 1) if image.shape[-1] == 3 else image[..., 0] - image[..., 1]


def figure_autoencoder(t: Section, out: Path):
    """Frames and their reconstructions, demonstrated and predicted actions; without the checkpoint or the
    demonstrations (an export) it draws nothing, and figures drawn before stay."""
    ckpt = t.task.outputs.checkpoint(t.cells[-1], t.seeds[0])
    demos = t.task.outputs.demos
    if not ckpt.exists() or not demos.exists():
        return
    spec, model, _ = load_model(ckpt)
    obs, actions = t.task.load_demos(demos)[0]
    frames = obs[np.linspace(0, len(obs) - 1, 4).astype(int)]
    fig, axes = plt.subplots(2, 4, figsize=(8, 4))
    for i, frame in enumerate(frames):
        kw = {} if frame.shape[-1] == 3 else {"cmap": "coolwarm", "vmin": -1, "vmax": 1}
        axes[0, i].imshow(_shown(np.asarray(pooled(model.prepare(frame), spec.pool))), **kw)
        axes[1, i].imshow(_shown(np.asarray(model.decoder(model.encode(frame)))), **kw)
        axes[0, i].axis("off"), axes[1, i].axis("off")
    axes[0, 0].set_title("frame (pooled)", fontsize=8, loc="left")
    axes[1, 0].set_title("decoded", fontsize=8, loc="left")
    fig.tight_layout()
    fig.savefig(out / "autoencoder.png", dpi=120)
    plt.close(fig)

    def body(state, frame):
        state, z = model.actor.step(state, model.encode(frame))
        return state, spec.policy.mode(z)

    _, predicted = jax.lax.scan(body, model.actor.cell.init_state(), jnp.asarray(obs))
    fig, axes = plt.subplots(3, 1, figsize=(7, 5), sharex=True)
    for k, name in enumerate(t.task.action_names):
        axes[k].plot(actions[:, k], lw=0.8, label="demonstrated")
        axes[k].plot(np.asarray(predicted)[:, k], lw=0.8, label="predicted (mode)")
        axes[k].set_ylabel(name)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("frame")
    fig.tight_layout()
    fig.savefig(out / "actions.png", dpi=120)
    plt.close(fig)


#: A run folder's lap tables of its MCAP logs, where an export (reports/export_results.py) keeps them instead.
LOG_LAPS = "laps_from_log.json"


def segment_logs(folder: Path) -> list[tuple[str, Lap, list[str]]]:
    """(log name, lap, the warnings reading the log gave) of every lap in the folder's MCAP logs."""
    laps = []
    for log in sorted(folder.glob("log*.mcap")):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                laps += [(log.name, lap, [str(w.message) for w in caught]) for lap in segment_laps(read_run_log(log))]
            except RunLogError as err:  # e.g. damaged before its first pose: no lap to show
                print(f"warning: {err}", file=sys.stderr)
    return laps


def log_laps_json(laps: list[tuple[str, Lap, list[str]]]) -> str:
    """`segment_logs`'s laps as the JSON file `LOG_LAPS` (every field, so that the tables come out the same)."""
    return json.dumps([{"log": name, "lap": asdict(lap), "warnings": warns} for name, lap, warns in laps], indent=1)


def log_laps(folder: Path) -> list[tuple[str, Lap, list[str]]]:
    """`segment_logs` of the folder; where it has no log but an exported `LOG_LAPS`, the laps in that."""
    exported = folder / LOG_LAPS
    if any(folder.glob("log*.mcap")) or not exported.exists():
        return segment_logs(folder)
    return [(row["log"], Lap(**row["lap"]), row["warnings"]) for row in json.loads(exported.read_text())]


def mcap_lap_tables(t: Section, seed: int) -> dict[str, list]:
    """Per cell: the laps segmented from its fine-tuning run's MCAP logs (seed `seed`)."""
    tables = {}
    for cell in t.cells:
        if laps := log_laps(t.task.outputs.run("finetune", cell, seed)):
            tables[cell] = laps
    return tables


def _pretraining_and_evaluation(section: dict, lines: list):
    """The pretraining figures and the before/after evaluation table of one task's section."""
    t = section["outputs"]
    lines += ["### Pretraining", "", f"![validation loss]({t.name}/pretrain_val_loss.png)", "",
              f"![autoencoder]({t.name}/autoencoder.png)", "", f"![actions]({t.name}/actions.png)", "",
              "### Evaluation before and after fine-tuning", ""]
    _eval_table(t, section["before"], section["after"], lines)


def diverged_seeds(t: Section, stage: str, cell: str) -> str:
    """The seeds whose `stage` run diverged, each with the laps it finished ("1 (0 laps), 2 (1 lap)"), or "—"."""
    found = [(s, len(m["laps"])) for s in t.seeds if (m := t.metrics(stage, cell, s)) and "diverged" in m]
    return ", ".join(f"{s} ({n} lap{'s' * (n != 1)})" for s, n in found) or "—"


def _eval_table(t: Section, before: dict, after: dict, lines: list):
    lines += [f"| cell | median return, pretrained | median return, fine-tuned | {t.task.labels.episodes} × seeds | "
              "seeds whose fine-tuning diverged (evaluated after their last good lap) |", "|---|---|---|---|---|"]
    for cell in t.cells:
        b, a = (f"{np.median(v):.1f}" if v else "—" for v in (before.get(cell), after.get(cell)))  # —: not fine-tuned
        lines.append(f"| {cell} | {b} | {a} | {len(before.get(cell, []))} | {diverged_seeds(t, 'finetune', cell)} |")


def _shift_row(title: str, who: str, initial: float, first: float, best: float, seeds="", digits: int = 1) -> str:
    return (f"| {title} | {who} | {initial:.{digits}f} | {first:.{digits}f} | {best:.{digits}f} | "
            f"{'yes' if recovered(initial, best) else 'no'} | {seeds} |")


def _shift_lines(rows: list[dict], title: str, paper: list[tuple] = (), per_seed: bool = False) -> list[str]:
    """Our shift table (medians over seeds; with `per_seed`, each seed's run below, as the paper's rows are runs),
    then the paper's rows (cell, initial, first, best) where it has them."""
    lines = [f"| {title} | cell | initial | first after shift | best after shift | recovered | seeds |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(_shift_row(title, r["cell"], r["initial"], r["first_after_shift"], r["best_after_shift"],
                                r["seeds"]))
        lines += [_shift_row(title, f"{r['cell']}, seed {s}", m["initial"], m["first_after_shift"],
                             m["best_after_shift"]) for s, m in r["per_seed"].items() if per_seed]
    if not rows:
        lines.append(f"| {title} | (no shifted lap finished) | | | | | |")
    return lines + [_shift_row(title, f"paper: {cell}", a, b, c, digits=0) for cell, a, b, c in paper]


#: The paper's real-car shift table (CT-RNN; initial = last un-shifted lap, first = first full shifted lap, best).
PAPER_LT_SHIFT = {"steering": [("ctrnn (real car)", 1901, -4854, -1708), ("ctrnn (real car)", 2418, -2376, -1064)],
                  "steering & sun": [("ctrnn (real car)", 1779, -1307, -938)]}


def summary_lines(cells: list[str], ours: dict[str, dict[str, list[float]]], lt_shift: list[dict] = ()) -> list[str]:
    """Paper vs ours per headline number: `ours[algorithm][cell]` are the evaluation returns over tracks × seeds;
    `lt_shift` LineTracking's steering-shift rows (`shift_table`), of which the CT-RNN's is the paper's."""
    lines = ["## Summary: the paper's headline numbers and ours", "",
             "CarRacing, evaluation reward after fine-tuning (mode action); ours: mean ± std [median] over tracks × "
             "seeds, gap = ours − paper (means).", "",
             "| headline | paper | ours | gap |", "|---|---|---|---|"]
    for algorithm, paper in CARRACING_AFTER_FINETUNING.items():
        for cell in cells:
            values = ours[algorithm].get(cell) or []
            mean, std = paper.get(cell, (np.nan, np.nan))
            mine = (f"{np.mean(values):.1f} ± {np.std(values):.1f} [{np.median(values):.1f}]" if values else "—")
            gap = f"{np.mean(values) - mean:+.1f}" if values and np.isfinite(mean) else "—"
            lines.append(f"| {algorithm}, {cell} | {mean:.1f} ± {std:.1f} | {mine} | {gap} |")
    lines += ["", "Data: `metrics/eval_finetuned/CELL_SEED.json`, `metrics/eval_ppo/CELL_SEED.json` (DVC outputs; "
              "MLflow stages `evaluate_finetuned`, `evaluate_ppo`).", ""]
    _, paper_initial, paper_first, paper_best = PAPER_LT_SHIFT["steering"][0]
    row = next((r for r in lt_shift if r["cell"] == "ctrnn"), None)
    lines += ["LineTracking, steering shift, CT-RNN (cumulative reward per lap; the paper's real car, ours simulated, "
              "median over seeds; data: `metrics/linetracking/shift/ctrnn_SEED.json`):", "",
              "| lap | paper | ours | gap |", "|---|---|---|---|"]
    for name, key, paper in (("last un-shifted", "initial", paper_initial),
                             ("first shifted", "first_after_shift", paper_first),
                             ("best shifted", "best_after_shift", paper_best)):
        lines.append(f"| {name} | {paper} | {row[key]:.1f} | {row[key] - paper:+.1f} |" if row
                     else f"| {name} | {paper} | — | — |")
    return lines + [""]


def mean_or_dash(values) -> str:
    """The mean to 2 decimals, or a dash where there is nothing (a cell that is not fine-tuned)."""
    return f"{np.mean(values):.2f}" if values else "—"


def markdown(p, group: str, sections: list[dict]) -> str:
    cr, lt = sections  # in the order of `sections_of`
    lines = [
        "# rtrrl report", "",
        f"Generated by `reports/make_report.py` from the pipeline outputs; MLflow group `{group}` "
        "(tag `rtrrl.group`; one child run per cell and seed).", "",
        *summary_lines(p.cells, {"RTRRL": cr["after"], "PPO": cr["ppo"]}, lt["shift"]),
        "## CarRacing", "",
        f"Cells {', '.join(p.cells)}; seeds {p.seeds}; {p.finetune.laps} fine-tuning laps; evaluation tracks "
        f"{p.env.eval_tracks}.", "",
    ]
    _pretraining_and_evaluation(cr, lines)
    lines += ["", "![evaluation](carracing/eval_boxplot.png)", "", *centreline_lines(cr["outputs"]),
              "### Fine-tuning", "",
              "Return of each fine-tuning lap (the sampled actions RTRRL learns from, on the fine-tuning track "
              f"{p.env.finetune_track}{' + 1000·seed' if p.env.track_per_seed else ''}):", "",
              "![laps](carracing/finetune_laps.png)", ""]
    if p.env.eval_every_lap:
        lines += ["The paper's line plot: the mode's median evaluation return over the evaluation tracks and seeds, "
                  "before fine-tuning (lap 0) and after each lap (±std):", "",
                  "![evaluation per lap](carracing/finetune_eval_laps.png)", ""]
    lines += ["Per-lap diagnostics (laps.jsonl; the same keys are in each run's MLflow metrics):", "",
              "![diagnostics](carracing/finetune_diagnostics.png)", "",
              "![trajectories](carracing/finetune_trajectories.png)", "",
              f"Data: `{cr['trajectories']}/laps.npz`.", "",
              "![evaluation trajectories](carracing/eval_trajectories.png)", "",
              f"Data: {', '.join(f'`{f}`' for f in cr['eval_trajectories']) or '—'}.", "",
              "### Distribution shift (steering offset)", "",
              f"δ_s = {p.shift.delta} after N_s = {p.shift.after_steps} steps. Initial: last un-shifted lap; first "
              "after shift: first fully shifted lap; best: the best fully shifted lap; medians over seeds.", ""]
    lines += _shift_lines(cr["shift"], "steering")
    lines += ["", "The paper's CarRacing shift table measures something else (the evaluation tracks, mode): the "
              "pretrained model, the pretrained model with the shift, and after fine-tuning with it:", "",
              "| cell | paper: initial eval | paper: initial eval, shifted | paper: after fine-tuning |",
              "|---|---|---|---|"]
    lines += [f"| {cell} (paper) | " + " | ".join(f"{m:.2f} ± {sd:.2f}" for m, sd in columns) + " |"
              for cell, columns in CARRACING_SHIFT.items()]
    lines += ["", "![shift laps](carracing/shift_laps.png)", "", "### PPO baseline", "",
              f"Recurrent PPO on the same checkpoints, laps and evaluation tracks (clip {p.ppo.clip}, {p.ppo.epochs} "
              f"epochs per lap, truncated BPTT over {p.ppo.chunk} steps; γ, λ, learning rates and penalty as RTRRL's). "
              "Evaluation return over tracks × seeds:", "",
              "| cell | RTRRL median | RTRRL mean ± std | PPO median | PPO mean ± std | tracks × seeds | "
              "seeds whose PPO diverged |", "|---|---|---|---|---|---|---|"]
    for cell in p.cells:
        r, q = cr["after"].get(cell) or [np.nan], cr["ppo"].get(cell) or [np.nan]
        lines.append(f"| {cell} | {np.median(r):.1f} | {np.mean(r):.1f} ± {np.std(r):.1f} | {np.median(q):.1f} | "
                     f"{np.mean(q):.1f} ± {np.std(q):.1f} | {len(cr['ppo'].get(cell, []))} | "
                     f"{diverged_seeds(cr['outputs'], 'ppo', cell)} |")
    lines += ["", "![PPO laps](carracing/ppo_laps.png)", ""]

    q = p.linetracking
    lines += [
        "## LineTracking (simulated RoboRacer, event camera)", "",
        f"Cells {', '.join(q.cells)} cloned, {', '.join(q.finetune_cells)} fine-tuned, {', '.join(q.shift_cells)} "
        f"shifted; seeds {p.seeds}; {q.laps} fine-tuning laps on the `{q.layout}` line; "
        f"evaluation: {q.eval_laps} consecutive laps from the start line; operator intervention beyond {q.d_max} m.",
        "",
    ]
    _pretraining_and_evaluation(lt, lines)
    lines += ["", "Interventions per evaluation lap (mean over laps and seeds):", "",
              "| cell | pretrained | fine-tuned |", "|---|---|---|"]
    for cell in q.cells:  # the paper fine-tunes no LRU here (linetracking.finetune_cells)
        lines.append(f"| {cell} | {mean_or_dash(lt['interventions_before'].get(cell))} | "
                     f"{mean_or_dash(lt['interventions_after'].get(cell))} |")
    lines += ["", "![evaluation](linetracking/eval_boxplot.png)", "", "### Fine-tuning", "",
              "![laps](linetracking/finetune_laps.png)", "",
              "![interventions](linetracking/finetune_intervention.png)", "",
              "![diagnostics](linetracking/finetune_diagnostics.png)", "",
              "![trajectories](linetracking/finetune_trajectories.png)", "",
              f"Data: `{lt['trajectories']}/laps.npz`.", "",
              "Evaluation laps with and without fine-tuning (× marks an operator intervention):", "",
              "![evaluation trajectories](linetracking/eval_trajectories.png)", "",
              f"Data: {', '.join(f'`{f}`' for f in lt['eval_trajectories']) or '—'}.", "",
              f"Lap tables segmented from the MCAP run logs (seed {p.seeds[0]}; `python -m rtrrl.logs.laps FILE`):", ""]
    for cell, laps in lt["mcap"].items():
        lines += [f"**{cell}**", "",
                  "| log | lap | duration [s] | reward | interventions | mean dist [m] | max dist [m] | complete |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {name} | {lap.index} | {lap.duration:.2f} | {lap.reward:.1f} | {lap.interventions} | "
                  f"{lap.mean_distance:.3f} | {lap.max_distance:.3f} | {lap.complete} |" for name, lap, _ in laps]
        lines += [f"> {w}" for _, _, warns in laps[:1] for w in warns] + [""]
    lines += ["### Distribution shift", "",
              f"Steering offset δ_s = {q.shift_rad} rad after N_s = {q.shift_after_steps} steps; with and without "
              "sun.", ""]
    lines += (_shift_lines(lt["shift"], "steering", PAPER_LT_SHIFT["steering"], per_seed=True)
              + _shift_lines(lt["shift_sun"], "steering & sun", PAPER_LT_SHIFT["steering & sun"], per_seed=True)[2:])
    lines += ["", "![shift laps](linetracking/shift_laps.png)", "",
              "![shift + sun laps](linetracking/shift_sun_laps.png)", ""]
    return "\n".join(lines)


def task_figures(t: Section, out: Path, p) -> dict:
    """The task's figures and the numbers of its section: those of every task, then those of the stages and
    per-lap counts it has (PPO, the sun, interventions, MCAP lap tables)."""
    figures = out / t.name
    figures.mkdir(parents=True, exist_ok=True)
    figure_pretraining(t, figures)
    before, after = figure_eval(t, figures)
    figure_finetune(t, figures, "finetune", f"RTRRL fine-tuning ({t.title})")
    if t.task.evaluates_every_lap(p):
        figure_eval_per_lap(t, figures, "finetune", f"Evaluation after each RTRRL lap ({t.title})")
    figure_diagnostics(t, figures)
    section = {"outputs": t, "before": before, "after": after, "trajectories": figure_trajectories(t, figures),
               "eval_trajectories": figure_eval_trajectories(t, figures)}
    figure_autoencoder(t, figures)
    if "intervention" in t.task.summed_info:
        figure_finetune(t, figures, "finetune", "Interventions per lap", key="intervention", ylabel="interventions")
        section |= {"interventions_before": eval_values(t, "pretrained", "interventions"),
                    "interventions_after": eval_values(t, "finetuned", "interventions")}
    shift = f"Steering shift {t.task.labels.shift(t.task.setting(p, 'shift_delta'))}"
    figure_finetune(t, figures, "shift", shift)
    section["shift"] = shift_table(t, "shift")
    if "shift_sun" in t.task.stages:
        figure_finetune(t, figures, "shift_sun", f"{shift} + sun")
        section["shift_sun"] = shift_table(t, "shift_sun")
    if "ppo" in t.task.stages:
        figure_finetune(t, figures, "ppo", f"PPO fine-tuning ({t.title})")
        section["ppo"] = eval_values(t, "ppo")
    if t.task.logs_mcap:
        section["mcap"] = mcap_lap_tables(t, p.seeds[0])
    (figures / "shift_table.json").write_text(
        json.dumps({k: v for k, v in section.items() if k.startswith("shift")}, indent=1))
    return section


HTML_STYLE = """body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; }
table { border-collapse: collapse; margin: 1em 0; } th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; }
th { background: #f3f3f3; } img { max-width: 100%; } blockquote { color: #555; }"""


def html_page(page: str) -> str:
    """The Markdown report as one self-contained HTML page (the figures stay files beside it)."""
    import markdown as md

    body = md.markdown(page, extensions=["tables"])
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>rtrrl report</title>"
            f"<style>{HTML_STYLE}</style></head>\n<body>\n{body}\n</body></html>\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--out", type=Path, default=Path("reports"))
    args = parser.parse_args(argv)
    try:
        p = load_params(args.params)
    except ConfigError as err:
        sys.exit(f"error: {err}")
    sections = [task_figures(t, args.out, p) for t in sections_of(p)]
    group = hashlib.sha256(args.params.read_bytes()).hexdigest()[:12]
    page = markdown(p, group, sections) + "\n" + "\n".join(hyperparameter_lines(p.finetune, args.out / "sweeps"))
    (args.out / "report.md").write_text(page)
    (args.out / "report.html").write_text(html_page(page))
    count = sum(len(list((args.out / t.name).glob("*.png"))) for t in TASKS.values())
    print(f"wrote {args.out / 'report.md'}, {args.out / 'report.html'} and {count} figures in "
          f"{args.out}/{{carracing,linetracking}}")


if __name__ == "__main__":
    main()
