"""The report's tables: the shift table's medians over seeds, each seed's run below them where asked (the paper's
LineTracking rows are single runs), then the paper's rows; the seeds whose fine-tuning diverged."""

import json

from reports.make_report import PAPER_LT_SHIFT, Section, _eval_table, _shift_lines
from rtrrl.tasks import TASKS


def test_the_linetracking_shift_table_has_a_row_per_seed_under_the_median_and_the_papers_rows():
    per_seed = {0: {"initial": 2151.3, "first_after_shift": -183.8, "best_after_shift": -145.5},
                3: {"initial": 2325.2, "first_after_shift": -87.1, "best_after_shift": 2300.0}}
    median = {"initial": 2238.2, "first_after_shift": -135.5, "best_after_shift": 1077.3}
    rows = [{**median, "cell": "ctrnn", "seeds": 2, "per_seed": per_seed}]
    lines = _shift_lines(rows, "steering", PAPER_LT_SHIFT["steering"], per_seed=True)
    assert lines[2:] == [
        "| steering | ctrnn | 2238.2 | -135.5 | 1077.3 | no | 2 |",
        "| steering | ctrnn, seed 0 | 2151.3 | -183.8 | -145.5 | no |  |",
        "| steering | ctrnn, seed 3 | 2325.2 | -87.1 | 2300.0 | yes |  |",  # within 10 % of its last un-shifted lap
        "| steering | paper: ctrnn (real car) | 1901 | -4854 | -1708 | no |  |",
        "| steering | paper: ctrnn (real car) | 2418 | -2376 | -1064 | no |  |",
    ]
    assert _shift_lines(rows, "steering")[2:] == lines[2:3]  # without per_seed: the medians alone
    assert _shift_lines([], "steering")[2] == "| steering | (no shifted lap finished) | | | | | |"


def test_the_evaluation_table_names_the_seeds_whose_fine_tuning_diverged(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    task = TASKS["carracing"]
    runs = {("lru", 1): {"laps": [], "diverged": "lap 0 diverged"}, ("lru", 2): {"laps": [{}], "diverged": "lap 1"},
            ("lru", 0): {"laps": [{}] * 10}}
    for (cell, seed), summary in runs.items():
        path = task.outputs.metrics("finetune", cell, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary))
    lines = []
    _eval_table(Section(task, ["lru"], [0, 1, 2]), {"lru": [1.0, 3.0]}, {"lru": [2.0]}, lines)
    assert lines[2:] == ["| lru | 2.0 | 2.0 | 2 | 1 (0 laps), 2 (1 lap) |"]
    lines = []
    _eval_table(Section(task, ["lru"], [0]), {"lru": [1.0]}, {"lru": [2.0]}, lines)
    assert lines[2:] == ["| lru | 1.0 | 2.0 | 1 | — |"]
