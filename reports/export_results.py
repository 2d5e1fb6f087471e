"""Copy a run's results, small enough to commit: what reports/make_report.py reads, in the workspace's layout,
without checkpoints, demonstrations or MCAP logs.

    python reports/export_results.py --out FOLDER [--params params.yaml]

Run it where `dvc repro` ran (the repository root). FOLDER gets every metrics/**/*.json; every runs/**/laps.jsonl;
the trajectory files (.npz) that the report's trajectory figures and centreline table read, and no other; for each
LineTracking fine-tuning run, instead of its MCAP logs, their lap tables as
runs/linetracking/finetune/CELL_SEED/laps_from_log.json; params.yaml (as FOLDER/params.yaml, whatever --params
names); the report (report.md, report.html, carracing/, linetracking/, sweeps/) under FOLDER/reports/; and
export.json (the date, the workspace's git commit, the SHA-256 of params.yaml). The same report is made again
from it, inside the folder:

    cd FOLDER && python REPO/reports/make_report.py

FOLDER must be new, empty or an earlier export (it has export.json). An earlier export is replaced: its
metrics/, runs/, reports/, params.yaml and export.json go first, nothing else in it, nothing outside it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

from reports.make_report import LOG_LAPS, log_laps_json, sections_of, segment_logs, trajectory_data
from rtrrl.config import ConfigError, load_params
from rtrrl.tasks import TASKS

#: The workspace's folders that an export copies from, in the same layout.
SOURCES = ("metrics", "runs", "reports")
#: What an export holds at its top; an earlier export's are removed before it is written again.
OWN = (*SOURCES, "params.yaml", "export.json")
#: The report's files, beside the figure folders of each task (`TASKS`).
REPORT = (Path("reports/report.md"), Path("reports/report.html"))


class ExportError(Exception):
    """Why nothing was exported (one line)."""


def result_files(p) -> list[Path]:
    """The workspace's files that the report reads and the export copies, relative to it."""
    if not (metrics := sorted(Path("metrics").rglob("*.json"))):
        raise ExportError("metrics/: no results to export here (run the pipeline first: dvc repro)")
    return [*metrics, *sorted(Path("runs").rglob("laps.jsonl")), *trajectory_data(p)]


def report_files() -> list[Path]:
    """The report: the page in both forms and every file in its figure folders."""
    if missing := [str(path) for path in REPORT if not path.exists()]:
        raise ExportError(f"{', '.join(missing)}: not found; make the report first (python reports/make_report.py)")
    folders = [Path("reports") / name for name in (*TASKS, "sweeps")]
    return [*REPORT, *sorted(f for folder in folders for f in folder.rglob("*") if f.is_file())]


def lap_tables(p) -> dict[Path, str]:
    """`LOG_LAPS` of every fine-tuning run folder with MCAP logs (what the report's lap tables read), by path."""
    folders = [t.task.outputs.run("finetune", cell, seed)
               for t in sections_of(p) if t.task.logs_mcap for cell in t.cells for seed in t.seeds]
    return {folder / LOG_LAPS: log_laps_json(segment_logs(folder))
            for folder in folders if any(folder.glob("log*.mcap"))}


def check_out(out: Path):
    """Refuse a folder that is not new, empty or an earlier export, and one inside what the export reads."""
    if any(out.resolve().is_relative_to(Path(top).resolve()) for top in SOURCES):
        raise ExportError(f"{out}: inside the workspace's results; give a folder outside metrics/, runs/, reports/")
    if out.exists() and not (out.is_dir() and ((out / "export.json").is_file() or not any(out.iterdir()))):
        raise ExportError(f"{out}: exists and is not an earlier export (no export.json); give a new or empty folder")


def git_commit() -> str | None:
    """The workspace's commit, or None outside a git checkout."""
    try:
        found = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True)
    except FileNotFoundError:
        return None
    return found.stdout.strip() if found.returncode == 0 else None


def stamp(params: bytes) -> str:
    """export.json: when, from which commit and with which params.yaml the export was made."""
    return json.dumps({"date": datetime.now(UTC).isoformat(timespec="seconds"), "commit": git_commit(),
                       "params_sha256": hashlib.sha256(params).hexdigest()}, indent=1) + "\n"


def write(out: Path, files: list[Path], texts: dict[Path, str], params: bytes) -> list[Path]:
    """Replace an earlier export's own entries (`OWN`) with the files, the lap tables, params.yaml and the stamp;
    the files it wrote."""
    for name in OWN:
        old = out / name
        if old.is_dir():
            shutil.rmtree(old)
        elif old.exists():
            old.unlink()
    for path in files:
        (out / path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, out / path)
    for path, text in texts.items():
        (out / path).write_text(text)
    (out / "params.yaml").write_bytes(params)
    (out / "export.json").write_text(stamp(params))
    return [out / path for path in (*files, *texts, "params.yaml", "export.json")]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="the export's folder")
    parser.add_argument("--params", type=Path, default=Path("params.yaml"),
                        help="the run's params file (default: %(default)s)")
    args = parser.parse_args(argv)
    try:
        p = load_params(args.params)
        check_out(args.out)
        files = result_files(p) + report_files()
        texts = lap_tables(p)
    except (ConfigError, ExportError) as err:
        sys.exit(f"error: {err}")
    written = write(args.out, files, texts, args.params.read_bytes())
    total = sum(path.stat().st_size for path in written)
    print(f"exported {len(written)} files, {total / 2**20:.2f} MiB, to {args.out}")


if __name__ == "__main__":
    main()
