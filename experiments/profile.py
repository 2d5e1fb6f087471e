"""Select a profile: write params.yaml = experiments/profiles/paper.yaml + the profile's overrides.

    python experiments/profile.py smoke     # the whole pipeline on 2 CPU cores in minutes
    python experiments/profile.py paper     # the paper's protocol (what params.yaml holds in git)

The result is validated before it is written; DVC then reruns the stages whose parameters changed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml
from rtrrl.cli import PROFILES, profile_file

from rtrrl.config import ConfigError, load_params, params_to_dict


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("profile", help=f"one of: {', '.join(sorted(p.stem for p in PROFILES.glob('*.yaml')))}, "
                        "or a YAML file of overrides (e.g. a sweep's best parameters)")
    parser.add_argument("--out", type=Path, default=Path("params.yaml"))
    args = parser.parse_args(argv)
    paper = PROFILES / "paper.yaml"
    overrides = None if args.profile == "paper" else profile_file(args.profile)
    try:
        params = load_params(paper, overrides)  # an error names the file at fault: paper.yaml or the profile
    except ConfigError as err:
        sys.exit(f"error: {err}")
    header = f"# Profile '{args.profile}', written by experiments/profile.py from experiments/profiles/.\n"
    args.out.write_text(header + yaml.safe_dump(params_to_dict(params), sort_keys=False))
    print(f"wrote {args.out} (profile {args.profile})")


if __name__ == "__main__":
    main()
