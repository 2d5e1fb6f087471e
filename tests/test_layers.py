"""The import graph (docs/design.md § Layers): no upward arrow — the library (rtrrl/ without train/ and the
commands) imports no trainer, the trainers import no command, nothing in rtrrl/ imports a script, and the product's
scripts (experiments/, sweeps/, reports/) import no study (experiments/studies/) — and no circle."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Layers from the bottom; a module may import from its own layer and the ones below it.
LAYERS = ["library", "train", "commands", "scripts", "studies"]
COMMANDS = ("rtrrl.stages", "rtrrl.cli", "rtrrl.bench")
PACKAGES = ("rtrrl", "experiments", "sweeps", "reports")


def layer(module: str) -> str:
    if module.startswith("experiments.studies"):
        return "studies"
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


def modules() -> dict[str, Path]:
    """Every module of the four packages (the results archive holds no code)."""
    return {module_name(path): path for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))
            if "archive" not in path.relative_to(ROOT).parts}


def imported(tree: ast.AST, known: dict[str, Path]) -> set[str]:
    """The project's modules a file imports, at any depth (also inside functions), except under `if TYPE_CHECKING:`
    (annotations only); `from package import module` names the module."""
    hidden = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
              for n in ast.walk(node)}
    names = set()
    for node in ast.walk(tree):
        if id(node) in hidden:
            continue
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names |= {f"{node.module}.{alias.name}" for alias in node.names if f"{node.module}.{alias.name}" in known}
    return {n for n in names if n.split(".")[0] in PACKAGES}


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imported(ast.parse(path.read_text()), known) & set(known) for name, path in known.items()}


def test_no_module_imports_from_a_layer_above_its_own():
    upward = [f"{name} ({layer(name)}) imports {target} ({layer(target)})" for name, targets in graph().items()
              for target in sorted(targets) if LAYERS.index(layer(target)) > LAYERS.index(layer(name))]
    assert upward == []


def test_no_import_circle():
    edges = graph()
    circles, done = [], set()

    def visit(name, path):
        if name in path:
            circles.append(" -> ".join(path[path.index(name):] + [name]))
            return
        if name in done:
            return
        for target in sorted(edges.get(name, ())):
            visit(target, path + [name])
        done.add(name)

    for name in sorted(edges):
        visit(name, [])
    assert circles == []


def test_the_layers_are_what_the_design_says():
    assert layer("rtrrl.checkpoint") == layer("rtrrl.model") == layer("rtrrl.agent") == "library"
    assert layer("rtrrl.train.bc") == "train" and layer("rtrrl.stages") == "commands"
    assert layer("experiments.finetune") == layer("sweeps.driver") == layer("reports.make_report") == "scripts"
    assert layer("experiments.studies.clone_study") == "studies"
    known = modules()
    assert "rtrrl.train.bc" not in imported(ast.parse((ROOT / "rtrrl/checkpoint.py").read_text()), known)
    assert {"experiments.common", "experiments.pretrain"} <= graph()["experiments.studies.clone_study"]
