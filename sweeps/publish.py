"""A study's results as committed files: sweeps/studies/STUDY/{summary.json, best.yaml, importance.png, study.journal,
clones/}.

    python sweeps/publish.py --study-name bayes-lrcssm-capped_shaped      # also what every sweep does at its end

summary.json holds what the report's hyperparameter tables need: the study's kind (grid or bayes), cell,
profile, --set overrides, objective (sweeps/objective.py), checkpoints, the clones' evaluation returns per seed
("before", paired objective only), its trials (number, state, params, value, the seeds' evaluation returns, start and
end), the wall time from the first trial's start to the last one's end, the best trial, and Optuna's parameter
importances (fANOVA, over the completed trials). best.yaml is the best trial's parameters as a profile
(`python experiments/profile.py sweeps/studies/STUDY/best.yaml`); importance.png is Optuna's importance plot;
study.journal a copy of the study (Optuna's journal format, whatever storage the sweep used); clones/ the
checkpoints its trials fine-tune, so that it resumes on any machine (`--checkpoints sweeps/studies/STUDY/clones`):
behaviour cloning rebuilt on another CPU model gives other weights, and the study refuses those
(driver.check_clones).
"""

from __future__ import annotations

import argparse
import json
import shutil
from datetime import date
from pathlib import Path

import optuna
from optuna.trial import TrialState

from sweeps import driver

#: Where sweeps publish: the research record, one folder per study (DATE_STUDY, the date it was first published).
ARCHIVE = Path(__file__).resolve().parents[1] / "experiments" / "studies" / "archive"


def study_folder(study_name: str, root: Path = ARCHIVE) -> Path:
    """The folder of `study_name` under `root`: the one whose summary.json names it, else DATE_STUDY for today."""
    for summary_file in sorted(Path(root).glob("*/summary.json")):
        if json.loads(summary_file.read_text()).get("study") == study_name:
            return summary_file.parent
    return Path(root) / f"{date.today().isoformat()}_{study_name}"


def trial_row(trial) -> dict:
    stamp = lambda t: None if t is None else t.isoformat(timespec="seconds")
    return {"number": trial.number, "state": trial.state.name, "params": trial.params, "value": trial.value,
            "eval_returns": trial.user_attrs.get("eval_returns"), "start": stamp(trial.datetime_start),
            "end": stamp(trial.datetime_complete)}


def importances(study) -> dict[str, float]:
    """fANOVA importances over the completed trials; {} where Optuna cannot compute them (< 2 trials, or one
    value for every parameter)."""
    try:
        return {k: float(v) for k, v in optuna.importance.get_param_importances(study).items()}
    except (RuntimeError, ValueError, ZeroDivisionError):
        return {}


def busy_seconds(spans) -> float:
    """The length of the union of (start, end) datetime spans: the time at least one trial ran, so a study
    resumed later does not count the time between (trials that ended, complete or pruned)."""
    total, reach = 0.0, None
    for start, end in sorted(spans):
        if reach is None or start > reach:
            total, reach = total + (end - start).total_seconds(), end
        elif end > reach:
            total, reach = total + (end - reach).total_seconds(), end
    return total


def summary(study, kind: str, cell: str, profile: str | None, space: dict) -> dict:
    trials = study.get_trials(deepcopy=False)
    done = [t for t in trials if t.datetime_start and t.datetime_complete]
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best = max(complete, key=lambda t: t.value) if complete else None
    wall = ((max(t.datetime_complete for t in done) - min(t.datetime_start for t in done)).total_seconds()
            if done else 0.0)
    states = {s.name: sum(t.state == s for t in trials) for s in TrialState if any(t.state == s for t in trials)}
    meta = study.user_attrs
    return {"study": study.study_name, "kind": kind, "cell": cell, "profile": profile, "space": space,
            "overrides": meta.get("overrides", []), "objective": meta.get("objective", "median"),
            "draws": meta.get("draws", 1),
            "checkpoints": meta.get("checkpoints"), "clones": meta.get("clones", {}),
            "before": {key.removeprefix("before."): value for key, value in meta.items() if key.startswith("before.")},
            "states": states, "wall_seconds": wall,
            # a killed trial's end is when it was found
            "busy_seconds": busy_seconds((t.datetime_start, t.datetime_complete) for t in done
                                         if t.state in (TrialState.COMPLETE, TrialState.PRUNED)),
            "best": None if best is None else trial_row(best),
            "importances": importances(study) if len(complete) >= 2 else {}, "trials": [trial_row(t) for t in trials]}


def importance_figure(study, path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import warnings

    import matplotlib.pyplot as plt
    from optuna.exceptions import ExperimentalWarning

    warnings.filterwarnings("ignore", category=ExperimentalWarning)
    try:
        ax = optuna.visualization.matplotlib.plot_param_importances(study)
    except (RuntimeError, ValueError, ZeroDivisionError):
        return False
    ax.figure.set_size_inches(6, 3.5)
    ax.figure.tight_layout()
    ax.figure.savefig(path, dpi=120)
    plt.close(ax.figure)
    return True


def copy_to_journal(study, path: Path):
    """The study, trial by trial, into a fresh journal file at `path` (whatever storage it lives in)."""
    from optuna.storages.journal import JournalFileBackend

    path.unlink(missing_ok=True)
    optuna.copy_study(from_study_name=study.study_name, from_storage=study._storage,
                      to_storage=optuna.storages.JournalStorage(JournalFileBackend(str(path))))


def copy_clones(study, folder: Path):
    """The checkpoints whose weights digests the study recorded (user attributes "clones", found in
    "checkpoints") into `folder`; one that is gone or whose weights changed since is left out."""
    from rtrrl.checkpoint import weights_digest

    source = Path(study.user_attrs.get("checkpoints", ""))
    for name, digest in study.user_attrs.get("clones", {}).items():
        src, dst = source / name, folder / name
        if dst.exists() and weights_digest(dst) == digest:
            continue
        if src.exists() and weights_digest(src) == digest:
            folder.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)


def publish(study, kind: str, cell: str, profile: str | None, space: dict, folder: Path | None = None) -> Path:
    """Write the study's files into `folder` (default: its `study_folder`); returns the folder."""
    folder = Path(folder or study_folder(study.study_name))
    folder.mkdir(parents=True, exist_ok=True)
    data = summary(study, kind, cell, profile, space)
    (folder / "summary.json").write_text(json.dumps(data, indent=1))
    driver.write_best(study, folder / "best.yaml")
    if data["importances"]:
        importance_figure(study, folder / "importance.png")
    copy_to_journal(study, folder / "study.journal")
    copy_clones(study, folder / "clones")
    return folder


def finish(study, args):
    """At a sweep's end: the best parameters (`write_best`) and the study's committed files (sweeps/publish.py)."""
    driver.write_best(study, args.best_out)
    meta = study.user_attrs
    folder = publish(study, meta["kind"], meta["cell"], meta["profile"], meta["space"],
                     study_folder(study.study_name, args.publish_dir or ARCHIVE))
    print(f"study files: {folder}/")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study-name", required=True)
    parser.add_argument("--storage", default=None,
                        help="RDB URL or a .journal file; default: sweeps/results/STUDY.journal")
    parser.add_argument("--out", type=Path, default=None,
                        help="default: the study's folder in experiments/studies/archive/ (DATE_STUDY)")
    args = parser.parse_args(argv)
    study = optuna.load_study(study_name=args.study_name, storage=driver.storage(args.storage, args.study_name))
    meta = study.user_attrs
    if "kind" not in meta:
        raise SystemExit(f"error: study {args.study_name} was not started by sweeps/grid.py or sweeps/bayes.py")
    folder = publish(study, meta["kind"], meta["cell"], meta["profile"], meta["space"], args.out)
    print(f"wrote {folder}/")


if __name__ == "__main__":
    main()
