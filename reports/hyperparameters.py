"""The report's hyperparameter tables: the paper's grid, Bayesian ranges and final configuration, each beside
ours, from the studies the sweeps publish (sweeps/studies/STUDY/summary.json, `sweeps/publish.py`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

STUDIES = Path(__file__).resolve().parents[1] / "experiments" / "studies" / "archive"

#: The paper's tables (appendix "RTRRL Algorithm Details").
PAPER_GRID = {"actor_lr": "1e-3, 1e-4, 1e-5, 1e-6", "critic_lr": "1e-3, 1e-4, 1e-5", "entropy": "0, 1e-3, 1e-4",
              "penalty": "0, 1e-2, 1e-4, 1e-5", "warmup_steps": "0, 1000, 3000, 10000"}
PAPER_BAYES = {"actor_lr": "[1e-7, 1e-4]", "critic_lr": "[1e-5, 1e-2]", "penalty": "0, 1e-2, 1e-5",
               "warmup_steps": "0, 1000, 3000", "decay": "(schedules: not listed)", "anchor": "— (ours)"}
PAPER_FINAL = {"gamma": 0.99, "lam": 0.95, "actor_lr": 1e-6, "critic_lr": 1e-5, "entropy": 0.0, "penalty": 1e-5}
NAMES = {"actor_lr": "actor learning rate α_A", "critic_lr": "critic learning rate α_C", "entropy": "entropy η_H",
         "penalty": "parameter-change penalty η_P", "warmup_steps": "actor lr warmup steps", "decay": "actor lr decay",
         "gamma": "discount γ", "lam": "trace decay λ", "anchor": "behaviour anchor β_π"}
OBJECTIVE_WORDS = {"median": "median evaluation return (mode, tracks × seeds)",
                   "paired": "paired change, the median over episodes (mode, tracks × seeds) of after − before"}


def read_studies(folder: Path = STUDIES) -> list[dict]:
    """The published sweep studies (their summary.json), each with the folder it is in as "folder"."""
    return [json.loads(path.read_text()) | {"folder": str(path.parent)}
            for path in sorted(Path(folder).glob("*/summary.json"))]


def _relative(folder: str) -> str:
    """`folder` relative to the repository, where it is inside it."""
    path, root = Path(folder).resolve(), STUDIES.parents[2]
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)


def _fmt(value) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _header(study: dict) -> str:
    states = ", ".join(f"{n} {s.lower()}" for s, n in study["states"].items())
    overrides = "".join(f" `--set {item}`" for item in study.get("overrides", []))
    overrides += f", clones `{study['checkpoints']}`" if study.get("checkpoints") else ""
    busy = f", {study['busy_seconds'] / 3600:.1f} h with a trial running" if "busy_seconds" in study else ""
    return (f"Study `{study['study']}` ({study['cell']}, profile `{study['profile'] or 'params.yaml'}`{overrides}; "
            f"{states}; {study['wall_seconds'] / 3600:.1f} h from the first trial's start to the last one's end{busy}; "
            f"files in `{_relative(study['folder'])}/`). "
            f"Objective: {OBJECTIVE_WORDS[study.get('objective', 'median')]}.")


def grid_lines(study: dict) -> list[str]:
    """One factor at a time: each value's objective, the other factors at the baseline."""
    baseline = study["space"]["baseline"]
    done = [t for t in study["trials"] if t["state"] == "COMPLETE"]
    lines = [_header(study), "", "| hyperparameter | paper's values | ours: value → objective |", "|---|---|---|"]
    for name, paper in PAPER_GRID.items():
        cells = []
        for value in study["space"][name]["choices"]:
            point = {**baseline, name: value}
            found = [t["value"] for t in done if all(t["params"].get(k) == v for k, v in point.items())]
            mark = "**" if value == baseline[name] else ""
            cells.append(f"{mark}{_fmt(value)}{mark} → {found[0]:.1f}" if found else f"{_fmt(value)} → —")
        lines.append(f"| {NAMES[name]} | {paper} | {'; '.join(cells)} |")
    return lines + ["", "Bold: the baseline (the profile's value); every other row of a point is at the baseline.", ""]


def replicate_lines(study: dict) -> list[str]:
    """The study's best trials run again with other action noise (`experiments/studies/replicate.py`), where they
    were."""
    table = Path(study["folder"]) / "replicates.md"
    if not table.exists():
        return []
    return [f"The best trials again with other action noise (the same clones and tracks; "
            f"`python experiments/studies/replicate.py --study-name {study['study']}`), "
            f"each replicate's paired change (episodes that rose):", "",
            *table.read_text().splitlines(), ""]


def bayes_lines(study: dict, figures: Path) -> list[str]:
    best = study["best"] or {"params": {}, "value": float("nan"), "number": "—"}
    lines = [_header(study), "", "| hyperparameter | paper's range | ours | best trial |", "|---|---|---|---|"]
    for name, paper in PAPER_BAYES.items():
        if name not in study["space"] and paper.endswith("(ours)"):
            continue  # a dimension of ours that this study did not search
        dist = study["space"].get(name, {})
        ours = (f"log-uniform [{_fmt(dist['log_uniform'][0])}, {_fmt(dist['log_uniform'][1])}]" if "log_uniform" in dist
                else ", ".join(map(_fmt, dist.get("choices", []))))
        lines.append(f"| {NAMES[name]} | {paper} | {ours} | {_fmt(best['params'].get(name, '—'))} |")
    lines += ["", f"Best: trial {best['number']}, objective {best['value']:.1f}.", ""]
    importance = Path(study["folder"]) / "importance.png"
    if importance.exists():
        shutil.copy(importance, figures / f"{study['study']}_importance.png")
        lines += [f"![parameter importance](sweeps/{study['study']}_importance.png)", ""]
    return lines


def final_lines(finetune) -> list[str]:
    """The paper's final table beside the configuration this report's runs used (params.yaml's `finetune`)."""
    lines = ["Final configuration: the paper's table and the one this report's runs used (`params.yaml`):", "",
             "| hyperparameter | paper | ours |", "|---|---|---|"]
    for name, paper in PAPER_FINAL.items():
        lines.append(f"| {NAMES[name]} | {_fmt(paper)} | {_fmt(getattr(finetune, name))} |")
    extra = {"adam": "Adam (the reference code's optax)", "delay_steps": "critic alone for the first steps",
             "sigma_max": "σ cap of the behaviour policy"}
    lines += [f"| {text} | — | {_fmt(getattr(finetune, name))} |" for name, text in extra.items()]
    return lines + [""]


def hyperparameter_lines(finetune, figures: Path, folder: Path = STUDIES) -> list[str]:
    """The section "Hyperparameters": grid, Bayesian sweep and final configuration."""
    studies = read_studies(folder)
    figures.mkdir(parents=True, exist_ok=True)  # a pipeline output, even before any study is published
    lines = ["## Hyperparameters", "", "Sweeps: `python sweeps/grid.py`, `python sweeps/bayes.py --trials 100` "
             "(docs/sweeps.md); each publishes its study to `experiments/studies/archive/`.", ""]
    for kind, title, render in (("grid", "Grid search", grid_lines), ("bayes", "Bayesian sweep", None)):
        mine = [s for s in studies if s["kind"] == kind]
        lines += [f"### {title}", ""]
        if not mine:
            lines += [f"No {kind} study published yet; the paper's values: "
                      + "; ".join(f"{NAMES[k]} {v}"
                                  for k, v in (PAPER_GRID if kind == "grid" else PAPER_BAYES).items()),
                      ""]
        for study in mine:
            lines += grid_lines(study) if render else bayes_lines(study, figures)
            lines += replicate_lines(study)
    return lines + ["### Final configuration", ""] + final_lines(finetune)
