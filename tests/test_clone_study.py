"""The clone study resumes a killed study only under the settings that made its runs."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import clone_study  # noqa: E402


def parse(argv):
    return clone_study.parse_args(argv)


def test_a_study_resumes_with_more_seeds_but_refuses_other_settings_naming_them(tmp_path):
    out = tmp_path / "study"
    clone_study.check_resumable(out, clone_study.study_settings(parse(["--out", str(out), "--seeds", "0"])))
    (out / "runs").mkdir()
    clone_study.check_resumable(out, clone_study.study_settings(parse(["--out", str(out), "--seeds", "0", "1"])))
    with pytest.raises(SystemExit, match="epochs: 20 there, 5 now"):
        clone_study.check_resumable(out, clone_study.study_settings(parse(["--out", str(out), "--epochs", "5"])))
    settings = clone_study.study_settings(parse(["--out", str(out)]))
    settings["driver"]["top_speed"] = 80.0  # a changed demonstrator makes other demos
    with pytest.raises(SystemExit, match="driver"):
        clone_study.check_resumable(out, settings)


def test_runs_without_stored_settings_are_not_resumed(tmp_path):
    (tmp_path / "runs").mkdir()
    with pytest.raises(SystemExit, match="no settings.json"):
        clone_study.check_resumable(tmp_path, clone_study.study_settings(parse(["--out", str(tmp_path)])))
