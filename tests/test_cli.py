"""One default per setting: params.yaml (the paper profile), the params dataclasses, the library's configurations
and every command's flags agree; a flag or `--set` reaches its key in one step, and a bad one stops the
command with one line naming the flag and the key."""

import subprocess
import sys
from pathlib import Path

import pytest

from experiments import demos as demos_command
from experiments import evaluate as evaluate_command
from experiments import finetune as finetune_command
from experiments import pretrain as pretrain_command
from rtrrl.agent import AgentConfig
from rtrrl.config import Params, load_params
from rtrrl.train.ppo import PPOConfig

ROOT = Path(__file__).resolve().parents[1]

REQUIRED = {
    demos_command: ["--out", "x"],
    pretrain_command: ["--demos", "d", "--out", "m.eqx", "--cell", "lru"],
    evaluate_command: ["--checkpoint", "m.eqx", "--out", "e.json"],
    finetune_command: ["--checkpoint", "m.eqx", "--out", "run"],
}


def test_params_yaml_the_paper_profile_and_the_dataclasses_agree():
    assert load_params(ROOT / "params.yaml") == Params()


def test_the_libraries_defaults_are_the_params_defaults():
    p = Params()
    assert p.finetune.agent_config() == AgentConfig()
    assert PPOConfig.of(p.finetune, p.ppo) == PPOConfig()


@pytest.mark.parametrize("command", list(REQUIRED), ids=lambda m: m.__name__)
def test_every_command_without_flags_runs_the_paper_profile(command):
    args = command.parse_args(REQUIRED[command])
    assert args.params == Params()
    assert command.parse_args(REQUIRED[command] + ["--task", "linetracking"]).params == Params()


def test_a_flag_and_set_reach_their_key():
    argv = REQUIRED[finetune_command]
    p = finetune_command.parse_args(argv + ["--actor-lr", "1e-5", "--lambda", "0.9", "--adam", "--sigma-max", "0.2",
                                            "--renderer", "stock", "--laps", "3"]).params
    f = p.finetune
    assert (f.actor_lr, f.lam, f.adam, f.sigma_max, p.env.renderer, f.laps) == (1e-5, 0.9, True, 0.2, "stock", 3)
    assert finetune_command.parse_args(argv + ["--set", "finetune.actor_lr=1e-5"]).params.finetune.actor_lr == 1e-5
    assert finetune_command.parse_args(argv + ["--set", "ppo.chunk=8", "--chunk", "16"]).params.ppo.chunk == 8
    assert finetune_command.parse_args(argv + ["--algo", "ppo", "--ppo-epochs", "2"]).params.ppo.epochs == 2


def test_a_task_setting_flag_sets_the_tasks_key_and_the_stages():
    argv = REQUIRED[finetune_command]
    lt = finetune_command.parse_args(argv + ["--task", "linetracking", "--laps", "3", "--max-lap-steps", "400"])
    assert lt.stage == "finetune" and lt.params.linetracking.laps == 3 and lt.params.linetracking.max_lap_steps == 400
    shift = finetune_command.parse_args(argv + ["--shift-delta", "0.3", "--shift-after", "50", "--laps", "4"])
    s = shift.params.shift
    assert shift.stage == "shift" and (s.delta, s.after_steps, s.laps) == (0.3, 50, 4)
    assert shift.params.finetune.laps == Params().finetune.laps
    sun = finetune_command.parse_args(argv + ["--task", "linetracking", "--sun", "--shift-delta", "0.05"])
    assert sun.stage == "shift_sun" and sun.params.linetracking.shift_rad == 0.05
    demos = demos_command.parse_args(["--out", "x", "--task", "linetracking", "--episodes", "2", "--styles", "steady"])
    assert demos.params.linetracking.sessions == 2 and demos.params.linetracking.styles == ["steady"]
    evaluation = evaluate_command.parse_args(REQUIRED[evaluate_command] + ["--tracks", "1", "2", "--laps", "5"])
    assert evaluation.params.env.eval_tracks == [1, 2] and evaluation.params.linetracking.eval_laps == 5
    bc = pretrain_command.parse_args(REQUIRED[pretrain_command] + ["--censor", "--no-keep-best", "--hidden", "8"])
    assert bc.params.pretrain.censor == [] and not bc.params.pretrain.keep_best and bc.params.model.hidden == 8


@pytest.mark.parametrize("flags,message", [
    (["--actor-lr", "-1"], "error: --actor-lr: finetune.actor_lr: -1.0 is below the minimum 0"),
    (["--set", "finetune.actr_lr=1"], "error: --set: finetune.actr_lr: unknown key (known: laps, gamma"),
    (["--set", "finetune.lam=1.5"], "error: --set: finetune.lam: 1.5 is above the maximum 1"),
    (["--set", "finetune.lam"], "error: --set finetune.lam: expected KEY=VALUE"),
])
def test_a_bad_flag_stops_the_command_with_one_line_naming_flag_and_key(flags, message):
    result = subprocess.run([sys.executable, "experiments/finetune.py", *REQUIRED[finetune_command], *flags], cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 1 and len(result.stderr.splitlines()) == 1, result.stderr
    assert result.stderr.startswith(message), result.stderr


def test_every_command_has_help():
    commands = sorted(path.relative_to(ROOT).as_posix() for folder in ("experiments", "experiments/studies", "sweeps",
                                                                        "reports")
                      for path in (ROOT / folder).glob("*.py") if 'if __name__ == "__main__":' in path.read_text())
    assert "experiments/studies/replicate.py" in commands and len(commands) >= 18
    for script in commands:
        result = subprocess.run([sys.executable, script, "--help"], cwd=ROOT, capture_output=True, text=True,
                                timeout=300)
        assert result.returncode == 0 and "usage:" in result.stdout, script


def test_the_commands_start_from_params_yaml_as_dvc_does_and_from_another_file_with_params(tmp_path, monkeypatch):
    from experiments import common, profile

    smoke, paper = tmp_path / "params.yaml", tmp_path / "paper.yaml"
    profile.main(["smoke", "--out", str(smoke)])
    profile.main(["paper", "--out", str(paper)])
    monkeypatch.setattr(common, "PARAMS_YAML", smoke)  # the repository's params.yaml after `profile.py smoke`
    args = finetune_command.parse_args(REQUIRED[finetune_command])
    assert args.params == load_params(smoke) and args.params.finetune.laps == 2
    assert finetune_command.parse_args(REQUIRED[finetune_command] + ["--params", str(paper)]).params == Params()
    help_text = subprocess.run([sys.executable, "-c", "from experiments import finetune; finetune.parse_args(['-h'])"],
                               cwd=ROOT, capture_output=True, text=True).stdout
    assert "params.yaml, what dvc repro reads" in help_text
    monkeypatch.setattr(common, "PARAMS_YAML", tmp_path / "missing.yaml")  # none: the paper profile
    assert finetune_command.parse_args(REQUIRED[finetune_command]).params == Params()
