"""Profiles: YAML files that override some keys of params.yaml (`python experiments/profile.py NAME` writes the
result to params.yaml). The paper profile overrides nothing: it is the params dataclasses' defaults."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from rtrrl.config import ConfigError, Params, load_params, merge, params_to_dict, parse_params, read_yaml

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


def combined(profiles: list[str]) -> Params:
    """The paper profile with each profile's overrides on top, in order; an error names the file at fault."""
    data = params_to_dict(Params())
    for profile in profiles:
        path = profile_file(profile)
        if path is not None:
            data = merge(data, read_yaml(path))
            parse_params(data, str(path))
    return parse_params(data, "the paper profile")


#: The first line experiments/profile.py writes into params.yaml: "# Profile smoke + recommended: ..."
_HEADER = re.compile(r"# Profile (.+?): ")


def profile_label(path: Path, params: Params | None = None) -> str:
    """Which profile the params file `path` holds, as experiments/profile.py wrote it: "paper", "smoke",
    "recommended+smoke"; "smoke, edited" when its values are no longer that profile's; the file's name when no
    profile wrote it."""
    path = Path(path)
    match = _HEADER.match(path.read_text().split("\n", 1)[0]) if path.exists() else None
    if match is None:
        return path.name
    names = [name.strip() for name in match.group(1).split(" + ")]
    label = "+".join(names)
    try:
        same = (params or load_params(path)) == combined(names)
    except ConfigError:
        same = False
    return label if same else f"{label}, edited"
