"""The clone study resumes a killed study only under the settings that made its runs."""


import pytest

from experiments.studies import clone_study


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


def test_the_modified_return_is_rescored_at_other_penalty_scales_from_the_same_episodes():
    """r(k') = r_standard − (k'/k)·(r_standard − r(k)): at k' = 0 the standard return, at k/2 the midpoint."""
    runs = [{"cell": "lru", "mode": [{"return": 600.0, "return_standard": 850.0},
                                     {"return": 400.0, "return_standard": 900.0}]}]
    summary, lines = clone_study.rescored_lines(runs, ["lru", "ctrnn"], 0.1)
    at = summary["lru/mode_median_return_at_k"]
    assert at == pytest.approx({"0.1": 500.0, "0.2": 125.0, "0.05": 687.5, "0.02": 800.0, "0.0": 875.0})
    assert lines[-1] == "| lru | 500.0 | 125.0 | 687.5 | 800.0 | 875.0 |"
    assert "ctrnn/mode_median_return_at_k" not in summary


def test_a_run_without_its_checkpoint_is_made_again(tmp_path):
    """A fresh clone of the repository has the committed results but not the checkpoints the fine-tuning study needs."""
    for cell, seed in (("lru", 0), ("lru", 1)):
        clone_study.save_run(tmp_path, {"cell": cell, "seed": seed})
    clone_study.checkpoint_file(tmp_path, "lru", 1).parent.mkdir()
    clone_study.checkpoint_file(tmp_path, "lru", 1).write_bytes(b"")
    assert clone_study.unfinished(tmp_path, ["lru"], [0, 1, 2]) == [("lru", 0), ("lru", 2)]
