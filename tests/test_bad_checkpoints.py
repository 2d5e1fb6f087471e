"""Every bad checkpoint is one line and exit code 1 from a command, naming the file and what is wrong with it
(missing, empty, not a checkpoint, truncated, corrupt), never a traceback; so is a diverged run. Random cuts and
byte flips of a real checkpoint load or raise `CheckpointError`, nothing else."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from experiments import evaluate, finetune
from experiments.common import run_command
from rtrrl.checkpoint import CheckpointError, load_model, save_model
from rtrrl.model import ModelSpec
from rtrrl.tasks import TASKS
from rtrrl.train.lap_run import RunDiverged

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def frames_checkpoint(tmp_path_factory) -> Path:
    """A CarRacing model (CNN encoder, H 8), as pretrain.py writes it."""
    spec = ModelSpec("lru", 8, TASKS["carracing"].action_scale, (96, 96, 3), latent=8)
    return save_model(tmp_path_factory.mktemp("ckpt") / "lru_0.eqx", spec, spec.build(jax.random.PRNGKey(0)),
                      {"stage": "pretrain"})


def one_line_error(main, argv) -> str:
    with pytest.raises(SystemExit) as exit:
        run_command(main, argv)
    message = exit.value.code
    assert isinstance(message, str) and message.startswith("error: ") and "\n" not in message, message
    return message


def bad_files(good: Path, folder: Path) -> dict[str, tuple[Path, str]]:
    """name → (file, what its error says)."""
    data = good.read_bytes()
    header_end = 8 + int.from_bytes(data[:8], "little")
    files = {"missing": (folder / "missing.eqx", b"", "checkpoint not found"),
             "empty": (folder / "empty.eqx", b"", "empty file"),
             "random bytes": (folder / "random.eqx", np.random.default_rng(0).bytes(100), "not an rtrrl checkpoint"),
             "text": (folder / "text.eqx", b"hello, not a model\n" * 10, "not an rtrrl checkpoint"),
             "cut in the header": (folder / "cut_header.eqx", data[: header_end - 20], "truncated"),
             "cut in the weights": (folder / "cut.eqx", data[: int(len(data) * 0.6)], "truncated"),
             "flipped byte": (folder / "flipped.eqx", data[:-50] + bytes([data[-50] ^ 4]) + data[-49:], "corrupt")}
    for name, (path, content, _) in files.items():
        if name != "missing":
            path.write_bytes(content)
    return {name: (path, what) for name, (path, _, what) in files.items()}


def test_every_bad_checkpoint_is_one_line_naming_the_file_and_what_is_wrong(frames_checkpoint, tmp_path):
    for name, (path, what) in bad_files(frames_checkpoint, tmp_path).items():
        message = one_line_error(evaluate.main, ["--checkpoint", str(path), "--out", str(tmp_path / "e.json"),
                                                 "--all-cores"])
        assert message.startswith(f"error: {path}: ") and what in message, (name, message)
    message = one_line_error(finetune.main, ["--checkpoint", str(tmp_path / "cut.eqx"), "--out", str(tmp_path / "run"),
                                             "--all-cores"])
    assert "truncated: " in message and "bytes of weights" in message


def test_the_command_line_says_it_in_one_line_with_exit_code_1(frames_checkpoint, tmp_path):
    cut = tmp_path / "cut.eqx"
    cut.write_bytes(frames_checkpoint.read_bytes()[:-1000])
    result = subprocess.run([sys.executable, "experiments/evaluate.py", "--checkpoint", str(cut), "--out",
                             str(tmp_path / "e.json")], cwd=ROOT, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert result.returncode == 1 and result.stderr.splitlines() == [
        f"error: {cut}: truncated: {len(cut.read_bytes()) - 8 - int.from_bytes(cut.read_bytes()[:8], 'little')} bytes "
        f"of weights, {len(frames_checkpoint.read_bytes()) - 8 - int.from_bytes(cut.read_bytes()[:8], 'little')} "
        "were written"], result.stderr


def test_a_diverged_run_is_one_line_with_exit_code_1(monkeypatch, tmp_path, frames_checkpoint):
    why = "lap 3 diverged (non-finite mean_td_error): not recorded; runs/x keeps its 3 good laps. Lower the rates."

    def diverges(*args, **kwargs):
        raise RunDiverged(why)

    monkeypatch.setattr(finetune, "run_finetune", diverges)
    argv = ["--checkpoint", str(frames_checkpoint), "--out", str(tmp_path / "run"), "--all-cores"]
    assert one_line_error(finetune.main, argv) == f"error: {why}"


def test_random_cuts_and_byte_flips_of_a_checkpoint_load_or_raise_a_checkpoint_error(tmp_path):
    spec = ModelSpec("lrcssm", 6, (1.0, 1.0), (5,))  # a vector model: cheap to rebuild 150 times
    good = save_model(tmp_path / "good.eqx", spec, spec.build(jax.random.PRNGKey(3)), {"stage": "pretrain"})
    data, rng = good.read_bytes(), np.random.default_rng(34)
    header_end = 8 + int.from_bytes(data[:8], "little")
    bad, refused = tmp_path / "bad.eqx", 0
    for i in range(150):
        in_weights = False
        if i % 3 == 0:
            mutated = data[: int(rng.integers(0, len(data)))]
        else:  # a bit flip, in the header one time in two
            mutated = bytearray(data)
            offset = int(rng.integers(0, header_end if i % 3 == 1 else len(data)))
            mutated[offset] ^= 1 << int(rng.integers(0, 8))
            in_weights = offset >= header_end
        bad.write_bytes(bytes(mutated))
        try:
            load_model(bad)
            assert not in_weights, "a flipped bit in the weights loaded as if it were the model"
        except CheckpointError as err:
            assert str(err).startswith(f"{bad}: ") and "\n" not in str(err)
            refused += 1
    assert refused > 100
