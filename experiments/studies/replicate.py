"""Replicates of a study's best trials: the same recipe, clones and tracks with other action noise, to tell a
recipe from a lucky draw. Every trial of a study fine-tunes clone s with the action noise of seed s, so a
trial's value is one draw of that noise, and a search keeps the luckiest draws.

    python experiments/studies/replicate.py --study-name bayes-lrcssm-val_loss_clones_seeds234_epyc --top 3 --draws 2

For each of the --top completed trials with the highest values and each draw d = 1 … --draws (counted after the
draws the study's trials were judged on, `sweeps/bayes.py --draws`), one
experiments/studies/finetune_study.py run (printed before it starts) with the study's cell, seeds, checkpoints, profile
and --set overrides, the trial's parameters, and the action noise of clone s from seed s + 100·d, into
STUDY_FOLDER/replicates/trial_N/noise_+M/ (resumable: rerun the command). --draws 0 --offsets 0 reruns
the trial itself (noise offset 0), which gives its value again. Then STUDY_FOLDER/replicates.md and
.json: per trial its value in the study, each draw's paired change (median over the episodes of after −
before, the same clone on the same track) with the episodes that rose, and the mean over the draws.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import yaml
from optuna.trial import TrialState

from experiments.profiles import profile_file
from sweeps import driver
from sweeps.objective import NOISE_DRAW_OFFSET
from sweeps.publish import study_folder

ROOT = driver.ROOT


def yaml_value(value) -> str:
    """`value` as YAML that reads back as the same value (PyYAML reads 1e-05 as a string, 1.0e-05 as a float)."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def best_trials(study, top: int) -> list:
    complete = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
    return sorted(complete, key=lambda t: t.value, reverse=True)[:top]


def replicate_command(study, trial, offset: int, out: Path, jobs: int) -> list[str]:
    """The finetune_study.py command line of `trial`'s recipe with the noise of seed s + `offset`."""
    meta = study.user_attrs
    params = driver.load(argparse.Namespace(params=ROOT / "params.yaml", profile=meta["profile"],
                                            overrides=meta["overrides"]))
    seeds = driver.trial_seeds(argparse.Namespace(seeds_per_trial=meta["seeds_per_trial"]), params)
    profile = meta["profile"] and profile_file(meta["profile"])
    command = [sys.executable, str(ROOT / "experiments/studies/finetune_study.py"), "--cells", meta["cell"],
               "--seeds", *map(str, seeds), "--checkpoints", meta["checkpoints"], "--noise-seed-offset", str(offset),
               "--jobs", str(jobs), "--out", str(out)]
    command += ["--profile", str(profile)] if profile else []
    for item in [*meta["overrides"], *(f"finetune.{k}={yaml_value(v)}" for k, v in sorted(trial.params.items()))]:
        command += ["--set", item]
    return command


def replicate(study, trial, offset: int, folder: Path, jobs: int) -> dict:
    """Run (or resume) one replicate; its paired change from the study's table."""
    out = folder / f"trial_{trial.number}" / f"noise_+{offset}"
    command = replicate_command(study, trial, offset, out, jobs)
    print(" ".join(command), flush=True)
    subprocess.run(command, check=True, cwd=ROOT)
    table = json.loads((out / "finetune_study.json").read_text())[study.user_attrs["cell"]]
    return {"noise_seed_offset": offset, "paired": table.get("delta_paired_median"),
            "episodes_improved": table.get("episodes_improved"), "episodes": len(table.get("returns_after", [])),
            "seeds_diverged": table.get("seeds_diverged", []), "folder": str(out.relative_to(folder.parent))}


def table_lines(rows: list[dict]) -> list[str]:
    draws = max((len(r["replicates"]) for r in rows), default=0)
    lines = ["| trial | params | in the study | " + " | ".join(f"replicate {i + 1}" for i in range(draws))
             + " | mean |",
             "|---|---|---|" + "---|" * draws + "---|"]
    for r in rows:
        cells = [f"{d['paired']:+.1f} ({d['episodes_improved']} of {d['episodes']}), noise +{d['noise_seed_offset']}"
                 if d["paired"] is not None else f"diverged, noise +{d['noise_seed_offset']}" for d in r["replicates"]]
        params = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                           for k, v in sorted(r["params"].items()))
        mean = "—" if r["mean"] is None else f"{r['mean']:+.1f}"
        lines.append(f"| {r['trial']} | {params} | {r['value']:+.1f} | " + " | ".join(cells) + f" | {mean} |")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study-name", required=True)
    parser.add_argument("--storage", default=None,
                        help="RDB URL or a .journal file; default: sweeps/results/STUDY.journal")
    parser.add_argument("--top", type=int, default=3, help="how many of the best completed trials")
    parser.add_argument("--draws", type=int, default=2, help="replicates per trial, noise seeds s + 100, s + 200, … "
                        "(after the study's own draws, sweeps/bayes.py --draws)")
    parser.add_argument("--offsets", type=int, nargs="*", default=[],
                        help="further noise seed offsets (0: the trial's own)")
    parser.add_argument("--jobs", type=int, default=2, help="finetune_study.py's (cell, seed) runs side by side")
    parser.add_argument("--out", type=Path, default=None,
                        help="default: the study's published folder (experiments/studies/archive/DATE_STUDY/)")
    args = parser.parse_args(argv)
    study = optuna.load_study(study_name=args.study_name, storage=driver.storage(args.storage, args.study_name))
    if "kind" not in study.user_attrs:
        sys.exit(f"error: study {args.study_name} was not started by sweeps/grid.py or sweeps/bayes.py")
    trials = best_trials(study, args.top)
    if not trials:
        sys.exit(f"error: study {args.study_name} has no completed trial")
    folder = args.out or study_folder(args.study_name)
    judged = study.user_attrs.get("draws", 1)  # the draws the trials were judged on (noise + 0 … + 100·(judged − 1))
    offsets = [NOISE_DRAW_OFFSET * d for d in range(judged, judged + args.draws)] + args.offsets
    rows = []
    for trial in trials:
        draws = [replicate(study, trial, offset, folder / "replicates", args.jobs) for offset in offsets]
        values = [d["paired"] for d in draws if d["paired"] is not None]
        rows.append({"trial": trial.number, "params": trial.params, "value": trial.value, "replicates": draws,
                     "mean": float(np.mean(values)) if values else None})
    (folder / "replicates.json").write_text(json.dumps(rows, indent=1))
    lines = table_lines(rows)
    (folder / "replicates.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
