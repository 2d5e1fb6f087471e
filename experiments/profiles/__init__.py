"""Profiles: YAML files that override some keys of params.yaml (`python experiments/profile.py NAME` writes the
result to params.yaml). The paper profile overrides nothing: it is the params dataclasses' defaults."""

from __future__ import annotations

import argparse
from pathlib import Path

PROFILES = Path(__file__).resolve().parent
#: The profile that overrides nothing (params.yaml as committed).
PAPER = "paper"


def names() -> list[str]:
    """Every profile's name: the paper profile and the YAML files here."""
    return sorted([PAPER, *(p.stem for p in PROFILES.glob("*.yaml"))])


def profile_file(profile: str) -> Path | None:
    """A profile's YAML: a name (experiments/profiles/NAME.yaml) or a path ending in .yaml/.yml; None for the
    paper profile, which overrides nothing."""
    if profile == PAPER:
        return None
    path = Path(profile)
    return path if path.suffix in (".yaml", ".yml") else PROFILES / f"{profile}.yaml"


def add_profile_argument(parser: argparse.ArgumentParser, base: str = "the paper profile (or --params)") -> None:
    parser.add_argument("--profile", default=None,
                        help=f"profile name ({', '.join(names())}) or YAML file applied over {base}")
