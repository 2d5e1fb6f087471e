"""The pipeline's first stage: check params.yaml before any stage touches an output, and say how long the run takes.

    python experiments/check.py                  # what `dvc repro` runs first (stage check_params)
    python experiments/check.py --params FILE    # any other params file

DVC deletes a stage's outputs before it runs the stage, so a stage that found a typo in params.yaml in its own check
had already lost them (and a `cache: false` output cannot be checked out again). Every stage depends on this one's
output (`params.ok`), so a bad file stops `dvc repro` here, with one line naming the key and the file (exit code 1),
and nothing else runs or is deleted. It checks what the stages check: the file (rtrrl.config: every key there, each
of its type and in its range) and the settings they build from it (the agent's, behaviour cloning's). Then one
line: the profile, how many stages the whole pipeline has and how long they take (experiments/estimate.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments.estimate import pipeline_line
from experiments.profiles import profile_label
from rtrrl.config import ConfigError, Params, load_params
from rtrrl.stages import bc_config
from rtrrl.tasks import TASKS
from rtrrl.train.ppo import PPOConfig

#: The check stage's output, which every stage of dvc.yaml depends on. Its text never changes, so a change of
#: params.yaml reruns only the stages whose own params changed.
OK_FILE = Path("params.ok")
OK_TEXT = "params.yaml passed experiments/check.py\n"


def check(params: Params, source: str) -> None:
    """Raise `ConfigError` for what a stage would refuse."""
    try:
        params.finetune.agent_config()
        for task in TASKS.values():
            bc_config(params, task)
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(f"{source}: {err}") from None
    PPOConfig.of(params.finetune, params.ppo)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--out", type=Path, default=OK_FILE, help="written when the file passes")
    args = parser.parse_args(argv)
    try:
        params = load_params(args.params)
        check(params, str(args.params))
    except ConfigError as err:
        sys.exit(f"error: {err}")
    print(pipeline_line(params, f"{args.params} (profile {profile_label(args.params, params)})"), flush=True)
    args.out.write_text(OK_TEXT)


if __name__ == "__main__":
    main()
