"""The import graph has no upward arrow (docs/design.md § Layers): the library (rtrrl/ without train/ and the
commands) imports no trainer, the trainers import no command, and nothing in rtrrl/ imports the scripts."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Layers from the bottom; a module may import from its own layer and the ones below it.
LAYERS = ["library", "train", "commands", "scripts"]
COMMANDS = ("rtrrl.stages", "rtrrl.cli", "rtrrl.bench")


def layer(module: str) -> str:
    if module.split(".")[0] in ("experiments", "sweeps", "reports"):
        return "scripts"
    if module.startswith("rtrrl.train"):
        return "train"
    if module.startswith(COMMANDS):
        return "commands"
    return "library"


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(tree: ast.AST) -> set[str]:
    """The rtrrl modules a file imports (at any depth, also inside functions)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return {n for n in names if n.split(".")[0] == "rtrrl"}


def test_no_module_imports_from_a_layer_above_its_own():
    upward = []
    for path in sorted((ROOT / "rtrrl").rglob("*.py")):
        name = module_name(path)
        for target in imported(ast.parse(path.read_text())):
            if LAYERS.index(layer(target)) > LAYERS.index(layer(name)):
                upward.append(f"{name} ({layer(name)}) imports {target} ({layer(target)})")
    assert upward == []


def test_the_layers_are_what_the_design_says():
    assert layer("rtrrl.checkpoint") == layer("rtrrl.model") == layer("rtrrl.agent") == "library"
    assert layer("rtrrl.train.bc") == "train" and layer("rtrrl.stages") == "commands"
    assert "rtrrl.train.bc" not in imported(ast.parse((ROOT / "rtrrl/checkpoint.py").read_text()))
