"""Select a profile: write params.yaml = the paper profile with the profiles' overrides, applied left to right.

    python experiments/profile.py smoke               # the whole pipeline on 2 CPU cores in minutes
    python experiments/profile.py recommended         # the headline: paper-like clones, the best fine-tuning recipe
    python experiments/profile.py recommended smoke   # ... at the smoke scale
    python experiments/profile.py paper               # the paper's protocol: params.yaml as committed

The paper profile is the params dataclasses' defaults (rtrrl/config.py); a profile (experiments/profiles/NAME.yaml,
or any YAML file such as a sweep's best.yaml) sets only what it changes. The result is validated before anything
is written, and the comments of the params file are kept. DVC then reruns the stages whose parameters changed.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq

from experiments.profiles import combined, names
from rtrrl.config import ConfigError, Params, params_to_dict

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def _update(node, value):
    """`node` (a ruamel mapping or sequence read from the old file) holding `value`, its comments and layout kept."""
    if isinstance(node, CommentedMap) and isinstance(value, dict) and set(node) == set(value):
        for key, item in value.items():
            node[key] = _update(node[key], item)
        return node
    if isinstance(node, CommentedSeq) and isinstance(value, list):
        node[:] = value
        return node
    return node if node == value and isinstance(node, type(value)) else value


def _float(x: float) -> str:
    """`repr(x)` with a dot in the mantissa (1.0e-06, not 1e-06), which YAML 1.1 readers also take for a float."""
    text = repr(x)
    mantissa, e, exponent = text.partition("e")
    return f"{mantissa}.0e{exponent}" if e and "." not in mantissa else text


def render(params: Params, old_text: str | None, header: str) -> str:
    """params.yaml's text: the old file's layout and comments with the new values (a plain dump if it has none)."""
    yaml, data = YAML(), params_to_dict(params)
    yaml.width, yaml.default_flow_style = 120, None  # lists of scalars in one line, as the committed file writes them
    yaml.representer.add_representer(type(None), lambda r, _: r.represent_scalar("tag:yaml.org,2002:null", "null"))
    yaml.representer.add_representer(float, lambda r, x: r.represent_scalar("tag:yaml.org,2002:float", _float(x)))
    try:
        doc = yaml.load(old_text) if old_text else None
    except Exception:  # a broken file is replaced whole
        doc = None
    doc = _update(doc, data) if isinstance(doc, CommentedMap) else data
    out = io.StringIO()
    yaml.dump(doc, out)
    body = out.getvalue().splitlines()
    while body and body[0].startswith("#"):  # the old header
        body.pop(0)
    return header + "\n".join(body) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("profiles", nargs="+", metavar="profile",
                        help=f"one of: {', '.join(names())}, or a YAML file of overrides (e.g. a sweep's best.yaml)")
    parser.add_argument("--out", type=Path, default=Path("params.yaml"))
    args = parser.parse_args(argv)
    try:
        params = combined(args.profiles)
    except ConfigError as err:
        parser.exit(1, f"error: {err}\n")
    chosen = " + ".join(args.profiles)
    how = "as it is" if args.profiles == ["paper"] else "with overrides"
    header = (f"# Profile {chosen}: the paper profile ({how}), written by experiments/profile.py.\n"
              "# Change a value here or select another profile: python experiments/profile.py --help\n")
    template = args.out if args.out.exists() else PARAMS  # whose layout and comments the new file keeps
    old = template.read_text() if template.exists() else None
    args.out.write_text(render(params, old, header))
    print(f"wrote {args.out} (profile {chosen})", file=sys.stderr)


if __name__ == "__main__":
    main()
