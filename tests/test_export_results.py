"""reports/export_results.py: the smoke pipeline's results without checkpoints, demonstrations or MCAP logs, a small
part of its outputs, from which reports/make_report.py makes the same report again (checked on the smoke pipeline
of tests/test_pipeline.py, which calls `check_the_report_is_made_again_from_its_export`); bad input stops it with
one line."""

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from tests.browser import images_loaded
from tests.test_pipeline import ROOT, run

OUTPUTS = ("metrics", "runs", "checkpoints", "data", "reports")


def files_under(folder: Path, tops=("",)) -> dict[Path, int]:
    """Every file under the `tops` of `folder`, relative to it, with its size."""
    return {f.relative_to(folder): f.stat().st_size for top in tops for f in (folder / top).rglob("*") if f.is_file()}


def report_bytes(folder: Path) -> dict[Path, bytes]:
    return {f: (folder / f).read_bytes() for f in files_under(folder, ("reports",))}


def check_the_report_is_made_again_from_its_export(clone: Path, env: dict, tmp_path: Path):
    """Export the pipeline outputs of `clone` (a finished smoke pipeline: tests/test_pipeline.py's, so that the
    suite runs it once), check what is in the export, and make the report again inside it."""
    outputs = {f: (clone / f).stat().st_mtime_ns for f in files_under(clone, OUTPUTS)}
    out = tmp_path / "export"
    summary = run([sys.executable, "reports/export_results.py", "--out", str(out)], clone, env).stdout
    assert re.fullmatch(rf"exported \d+ files, [\d.]+ MiB, to {out}\n", summary)
    assert {f: (clone / f).stat().st_mtime_ns for f in files_under(clone, OUTPUTS)} == outputs  # all still there

    exported = files_under(out)
    assert [f for f in exported if f.suffix in (".eqx", ".mcap") or "demos" in f.parts] == []
    assert {f.suffix for f in exported} == {".json", ".jsonl", ".npz", ".png", ".md", ".html", ".yaml"}
    assert Path("runs/linetracking/finetune/lrcssm_0/laps_from_log.json") in exported  # the MCAP log's lap table
    assert sum(exported.values()) * 10 < sum(files_under(clone, OUTPUTS).values())
    stamp = json.loads((out / "export.json").read_text())
    assert stamp["commit"] == run(["git", "rev-parse", "HEAD"], clone, env).stdout.strip()
    assert stamp["params_sha256"] == hashlib.sha256((clone / "params.yaml").read_bytes()).hexdigest()

    report = report_bytes(out)
    run([sys.executable, str(clone / "reports/make_report.py")], out, env)  # inside the export, as its docstring says
    assert (out / "reports/report.md").read_text() == report[Path("reports/report.md")].decode()
    assert report_bytes(out) == report  # every figure drawn again the same, the autoencoder's kept
    page = out / "reports/report.html"
    images = re.findall(r'<img [^>]*src="([^"]+)"', page.read_text())
    assert len(images) == report[Path("reports/report.md")].decode().count("![")
    assert [src for src in images if not (page.parent / src).is_file()] == []
    if shutil.which("chromium") or shutil.which("chromium-browser"):
        loaded, total = images_loaded(page)
        assert len(loaded) == total == len(images)

    again = run([sys.executable, "reports/export_results.py", "--out", str(out)], clone, env).stdout  # replaced
    assert again.split(",")[0] == summary.split(",")[0] and files_under(out).keys() == exported.keys()


def test_bad_input_stops_the_export_with_one_line(tmp_path):
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("not an export")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def refused(out: str, message: str):
        result = subprocess.run([sys.executable, str(ROOT / "reports/export_results.py"), "--out", out],
                                cwd=tmp_path, env=env, capture_output=True, text=True)
        assert (result.returncode, result.stdout, result.stderr) == (1, "", f"error: {message}\n")

    refused("new", "metrics/: no results to export here (run the pipeline first: dvc repro)")
    refused("taken", "taken: exists and is not an earlier export (no export.json); give a new or empty folder")
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "a.json").write_text("{}")
    refused("metrics/export", "metrics/export: inside the workspace's results; give a folder outside metrics/, "
                              "runs/, reports/")
    refused("new", "reports/report.md, reports/report.html: not found; make the report first "
                   "(python reports/make_report.py)")
    assert not (tmp_path / "new").exists() and (tmp_path / "taken" / "notes.txt").read_text() == "not an export"
