"""params.yaml parsing: typed values, every key required, and one clear message naming key and file for bad
input (from each command that reads it)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rtrrl.config import ConfigError, load_params

ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path, data, name="params.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_params_yaml_is_the_paper_profile_and_the_other_profiles_parse_over_it():
    paper = load_params(ROOT / "params.yaml")
    assert paper.seeds == [0, 1, 2, 3, 4] and paper.cells == ["ctrnn", "lru", "lrcssm"]
    assert paper.finetune.actor_lr == 1e-6 and paper.finetune.critic_lr == 1e-5 and paper.finetune.penalty == 1e-5
    assert paper.finetune.gamma == 0.99 and paper.finetune.lam == 0.95 and paper.finetune.laps == 10
    # 0.1 rad in the third lap (the paper: after 100 s, "typically during the third lap"; our laps take ≈ 14 s)
    assert paper.linetracking.shift_rad == 0.1 and paper.linetracking.shift_after_steps == 3_500
    profile = lambda name: load_params(ROOT / "params.yaml", ROOT / f"experiments/profiles/{name}.yaml")
    smoke = profile("smoke")
    assert smoke.seeds == [0] and smoke.finetune.gamma == 0.99  # overrides on top of the paper profile
    assert smoke.linetracking.cells == ["lrcssm"] and smoke.linetracking.layout == "oval"
    regime = profile("capped_shaped")
    assert regime.finetune.agent_config().sigma_max == 0.1 and regime.env.tile_shaping and regime.finetune.adam


def test_the_recommended_profile_is_trial_35_with_correlated_noise_on_paper_like_clones():
    """The headline recipe as a profile: 8 epochs selected by validation loss, capped_shaped, the study's trial 35
    (its parameters read from the published study), ρ 0.8 and a track per seed."""
    import json

    recommended = load_params(ROOT / "params.yaml", ROOT / "experiments/profiles/recommended.yaml")
    base = load_params(ROOT / "params.yaml", ROOT / "experiments/profiles/capped_shaped.yaml")
    assert (recommended.pretrain.epochs, recommended.pretrain.select_by, recommended.pretrain.keep_best) == (
        8, "val_loss", True)
    (study,) = [json.loads(p.read_text()) for p in ROOT.glob("experiments/studies/archive/*/summary.json")
                if json.loads(p.read_text())["study"] == "bayes-lrcssm-val_loss_clones_seeds234_epyc"]
    (trial,) = [t for t in study["trials"] if t["number"] == 35]
    f = recommended.finetune
    assert {name: getattr(f, name) for name in trial["params"]} == trial["params"]
    assert (f.noise_correlation, recommended.env.track_per_seed) == (0.8, True)
    for name in ("sigma_max", "adam", "delay_steps"):
        assert getattr(f, name) == getattr(base.finetune, name)
    assert recommended.env.tile_shaping == base.env.tile_shaping


@pytest.mark.parametrize(
    "override,message",
    [
        ({"finetune": {"actor_lr": -1e-3}}, "finetune.actor_lr: -0.001 is below the minimum 0"),
        ({"finetune": {"lam": 1.5}}, "finetune.lam: 1.5 is above the maximum 1"),
        ({"finetune": {"sigma_max": 0.05}}, "finetune.sigma_max: 0.05 must be greater than 0.05"),
        ({"finetune": {"noise_correlation": 1.0}}, "finetune.noise_correlation: 1.0 is above the maximum 0.999"),
        ({"ppo": {"chunk": 0}}, "ppo.chunk: 0 is below the minimum 1"),
        ({"finetune": {"laps": "ten"}}, "finetune.laps: expected int, got str 'ten'"),
        ({"pretrain": {"epoch": 3}}, "pretrain.epoch: unknown key"),
        ({"colour": "red"}, "colour: unknown key"),
        ({"finetune": {"decay": "sometimes"}}, "finetune.decay: 'sometimes' is not one of"),
        ({"cells": ["lru", "gru"]}, "cells: unknown cell type"),
        ({"seeds": [0, 1.5]}, r"seeds\[1\]: expected int"),
        ({"linetracking": {"styles": ["steady", "reckless"]}}, r"linetracking.styles\[1\]: 'reckless' is not one of"),
        ({"linetracking": {"shift_rad": 0.5}}, "linetracking.shift_rad: 0.5 is above the maximum 0.26"),
        ({"linetracking": {"cells": ["gru"]}}, "linetracking.cells: unknown cell type"),
        ({"linetracking": {"cells": ["ctrnn"], "finetune_cells": ["ctrnn", "lrcssm"]}},
         r"linetracking.finetune_cells: \['lrcssm'\] not in linetracking.cells \['ctrnn'\]"),
        ({"linetracking": {"shift_cells": ["gru"]}}, r"linetracking.shift_cells: \['gru'\] not in linetracking.cells"),
        ({"pretrain": {"select_by": "loss"}}, "pretrain.select_by: 'loss' is not one of"),
        ({"pretrain": {"censor": ["brake", "throttle"]}}, r"pretrain.censor: unknown action dimension\(s\) "
                                                          r"\['throttle'\]: choose from \['steer', 'gas', 'brake'\]"),
    ],
)
def test_bad_values_name_the_key_and_the_file(tmp_path, override, message):
    profile = write(tmp_path, override, "bad_profile.yaml")
    with pytest.raises(ConfigError, match=message) as err:
        load_params(ROOT / "params.yaml", profile)
    assert str(profile) in str(err.value)


def test_a_missing_or_broken_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: file not found"):
        load_params(tmp_path / "nope.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("finetune: [unclosed")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        load_params(broken)


def without(data: dict, dotted: str) -> dict:
    """A deep copy of `data` without the key `dotted` ("finetune.lam")."""
    out = yaml.safe_load(yaml.safe_dump(data))
    *parents, last = dotted.split(".")
    node = out
    for key in parents:
        node = node[key]
    del node[last]
    return out


@pytest.mark.parametrize("dotted,message", [
    ("finetune.lam", "finetune.lam: missing key"),
    ("shift", "shift: missing section"),
    ("linetracking.styles", "linetracking.styles: missing key"),
    ("seeds", "seeds: missing key"),
])
def test_every_section_and_key_is_required(tmp_path, dotted, message):
    params = write(tmp_path, without(yaml.safe_load((ROOT / "params.yaml").read_text()), dotted))
    expected = f"^{re.escape(str(params))}: {message}"
    with pytest.raises(ConfigError, match=expected):
        load_params(params)
    with pytest.raises(ConfigError, match=expected):  # a profile does not fill it in
        load_params(params, write(tmp_path, {"seeds": [0]}, "profile.yaml"))


COMMANDS = {  # every command that reads params.yaml, each given a params file without finetune.lam
    "stage": ["experiments/stage.py", "finetune", "--cell", "lru", "--seed", "0", "--params"],
    "report": ["reports/make_report.py", "--out", "{tmp}/reports", "--params"],
    "export": ["reports/export_results.py", "--out", "{tmp}/export", "--params"],
    "bayes": ["sweeps/bayes.py", "--trials", "1", "--params"],
    "grid": ["sweeps/grid.py", "--params"],
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_missing_key_stops_each_command_with_one_line(tmp_path, command):
    params = write(tmp_path, without(yaml.safe_load((ROOT / "params.yaml").read_text()), "finetune.lam"))
    argv = [a.format(tmp=tmp_path) for a in COMMANDS[command]]
    result = subprocess.run([sys.executable, *argv, str(params)], cwd=ROOT, capture_output=True, text=True,
                            env={**os.environ, "DVC_NO_ANALYTICS": "1"}, timeout=300)
    assert result.returncode == 1, result.stderr
    assert result.stderr.splitlines() == [f"error: {params}: finetune.lam: missing key (no defaults: the file "
                                          "must write it down)"], result.stderr


def test_an_unknown_censored_dimension_stops_the_pipeline_and_the_clone_study_with_one_line(tmp_path):
    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    data["pretrain"]["censor"] = ["throttle"]  # the car's pedal in LineTracking, where the policy only steers
    params = write(tmp_path, data)
    stage = subprocess.run([sys.executable, "experiments/stage.py", "pretrain", "--cell", "lru", "--seed", "0",
                            "--params", str(params)], cwd=ROOT, capture_output=True, text=True,
                           env={**os.environ, "DVC_NO_ANALYTICS": "1"}, timeout=300)
    assert stage.returncode == 1 and stage.stderr.splitlines() == [
        f"error: {params}: pretrain.censor: unknown action dimension(s) ['throttle']: choose from "
        "['steer', 'gas', 'brake'] (it applies to every task: carracing, linetracking)"], stage.stderr
    study = subprocess.run([sys.executable, "experiments/studies/clone_study.py", "--censor", "throttle", "--out",
                            str(tmp_path / "study")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert study.returncode == 1 and not (tmp_path / "study").exists(), study.stderr
    assert study.stderr.splitlines() == [
        "error: --censor: pretrain.censor: unknown action dimension(s) ['throttle']: choose from "
        "['steer', 'gas', 'brake'] (it applies to every task: carracing, linetracking)"], study.stderr
