"""Where the pipeline's stages write each task's files: the one definition of the paths that dvc.yaml lists
(tests/test_outputs.py checks dvc.yaml against it), the stages write, the report and the sweeps read. Kept free
of heavy imports, so that the sweep driver can read it before it spawns its workers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Outputs:
    """Where the pipeline's stages write one task's files, relative to the repository root (dvc.yaml lists the
    same paths; tests/test_outputs.py checks it). `stage` is a folder name: pretrain, eval_pretrained,
    eval_finetuned, eval_ppo, finetune, shift, shift_sun, ppo."""

    demos: Path
    prefix: str  # "" (CarRacing) or "linetracking/"

    def checkpoints(self) -> Path:
        return Path(f"checkpoints/{self.prefix}pretrain")

    def checkpoint(self, cell: str, seed: int) -> Path:
        return self.checkpoints() / f"{cell}_{seed}.eqx"

    def metrics(self, stage: str, cell: str, seed: int) -> Path:
        return Path(f"metrics/{self.prefix}{stage}/{cell}_{seed}.json")

    def run(self, stage: str, cell: str, seed: int, suffix: str = "") -> Path:
        """A run folder (fine-tuning stages) or, with `suffix`, a file (evaluation: .npz trajectories, .mcap log)."""
        return Path(f"runs/{self.prefix}{stage}/{cell}_{seed}{suffix}")


CARRACING_OUTPUTS = Outputs(Path("data/carracing/demos"), "")
LINETRACKING_OUTPUTS = Outputs(Path("data/linetracking/demos"), "linetracking/")
