"""Command-line flags made from the params dataclasses (rtrrl.config), so that every default is written once.

A command starts from its params file (`--params FILE`; else the command's default file, the experiment commands'
is the repository's params.yaml, what `dvc repro` reads; else the paper profile, `Params()`), applies its named flags
(`Flag`: `--actor-lr` sets `finetune.actor_lr`; type, choices and default come from the dataclass field),
then every `--set SECTION.KEY=VALUE` (any key of params.yaml, the value in YAML), and validates the result
as it validates params.yaml: a bad value stops the command with one line naming the key and the flag.
A flag may name a task setting instead of a key (`Task.keys`: `--laps` is `finetune.laps` for CarRacing,
`linetracking.laps` for LineTracking). docs/design.md § Configuration.
"""

from __future__ import annotations

import argparse
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from rtrrl.config import ConfigError, Params, load_params, merge, params_to_dict, parse_params, read_yaml
from rtrrl.tasks import TASKS, Task


@dataclass(frozen=True)
class Flag:
    """`name` (and `aliases`) set the params key `key` ("finetune.actor_lr") or the task setting `key` ("laps")."""

    name: str
    key: str
    help: str = ""
    aliases: tuple[str, ...] = ()


def resolve(key: str, task: Task) -> str:
    """The dotted params key of `key` for `task` (a key already dotted is itself)."""
    return key if "." in key else task.keys[key]


def field_of(dotted: str, base: Params | None = None) -> tuple[type, object]:
    """(type, value in `base`, default: the paper profile) of the params field `dotted`."""
    *sections, name = dotted.split(".")
    cls, default = Params, base or Params()
    for section in sections:
        cls, default = typing.get_type_hints(cls)[section], getattr(default, section)
    return typing.get_type_hints(cls)[name], getattr(default, name)


def _argparse_options(tp) -> dict:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):  # X | None: the flag gives an X
        (tp,) = [a for a in args if a is not type(None)]
        if tp is bool:
            return {"action": argparse.BooleanOptionalAction}
        return _argparse_options(tp)
    if tp is bool:
        return {"action": argparse.BooleanOptionalAction}
    if origin is Literal:
        return {"choices": list(args)}
    if origin is list:
        return {"nargs": "*", **_argparse_options(args[0])}
    return {"type": tp}


def _shown(default) -> str:
    return " ".join(map(str, default)) if isinstance(default, list) else str(default)


def add_flags(parser: argparse.ArgumentParser | argparse._ArgumentGroup, flags: list[Flag], base: Params | None = None):
    """Each flag with its field's type and choices; its help ends with the default, `base`'s value (the params the
    command starts from; default: the paper profile), per task where it differs."""
    for flag in flags:
        defaults = {task.name: field_of(resolve(flag.key, task), base) for task in TASKS.values()}
        tp = next(iter(defaults.values()))[0]
        shown = {_shown(default) for _, default in defaults.values()}
        default = shown.pop() if len(shown) == 1 else ", ".join(f"{name}: {_shown(d)}"
                                                                for name, (_, d) in defaults.items())
        keys = sorted({resolve(flag.key, task) for task in TASKS.values()})
        help_text = f"{flag.help + '; ' if flag.help else ''}{' / '.join(keys)} (default: {default})"
        options = _argparse_options(tp)
        if "action" not in options and "choices" not in options:
            options["metavar"] = flag.name.lstrip("-").upper().replace("-", "_")
        parser.add_argument(flag.name, *flag.aliases, dest=_dest(flag), default=None, help=help_text.replace("%", "%%"),
                            **options)


def _dest(flag: Flag) -> str:
    return "flag_" + flag.name.lstrip("-").replace("-", "_")


def add_params_arguments(parser: argparse.ArgumentParser, default: Path | None = None):
    """--params FILE (the starting point; default: `default` where that file exists, else the paper profile) and
    --set KEY=VALUE."""
    shown = f"{default}, what dvc repro reads" if default is not None else "the paper profile, params.yaml as committed"
    parser.add_argument("--params", dest="params_file", type=Path, default=None,
                        help=f"params file to start from (default: {shown})")
    parser.set_defaults(params_default=default)
    add_set_argument(parser)


def default_params(default: Path | None) -> Params:
    """The params a command starts from without --params: the file `default` where it exists, else the paper
    profile; raises ConfigError for a bad file."""
    return load_params(default) if default is not None and Path(default).exists() else Params()


def add_set_argument(parser: argparse.ArgumentParser):
    """--set KEY=VALUE (repeatable), into `args.overrides`; `with_overrides` applies them."""
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="set any params key, e.g. --set finetune.actor_lr=1e-5 (a YAML value; repeatable)")


def with_overrides(params: Params, overrides: list[str]) -> Params:
    """`params` with each "KEY=VALUE" of --set applied in turn (the value in YAML); raises ConfigError naming it."""
    data = params_to_dict(params)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"--set {item}: expected KEY=VALUE, e.g. finetune.actor_lr=1e-5")
        data = merge(data, _nested(key.strip(), yaml.safe_load(text)))
        params = parse_params(data, "--set")
    return params


def _nested(dotted: str, value) -> dict:
    out = value
    for part in reversed(dotted.split(".")):
        out = {part: out}
    return out


def params_from_args(parser: argparse.ArgumentParser, args, flags: list[Flag], task: Task,
                     keys: dict[str, str] | None = None, start: Params | None = None,
                     profile: Path | None = None) -> Params:
    """The params of this command: the start (`--params`, else `start`, else the parser's default file, else the
    paper profile), `profile`'s overrides on top, the given flags, then `--set`. `keys` re-targets flags for this
    run (e.g. `--laps` at the shift stage's laps). Bad values exit with one line naming the flag and the key."""
    try:
        if args.params_file:
            params = load_params(args.params_file)
        else:
            params = start or default_params(getattr(args, "params_default", None))
        if profile is not None:
            params = parse_params(merge(params_to_dict(params), read_yaml(profile)), str(profile))
        data = params_to_dict(params)
        for flag in flags:
            value = getattr(args, _dest(flag))
            if value is not None:
                key = resolve((keys or {}).get(flag.key, flag.key), task)
                data = merge(data, _nested(key, value))
                params = parse_params(data, flag.name)
        params = with_overrides(params, args.overrides)
    except ConfigError as err:
        parser.exit(1, f"error: {err}\n")
    return params
