"""The package's layers (docs/CONTRACTS.md "Layers"): no module imports a layer above
its own, counting imports inside functions too, and the package root holds only the
foundation modules."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "lapjax"
# the layers, lowest first; a module may import its own layer and any before it
LAYERS = [
    {"lapjax", "lapjax.errors", "lapjax.jsonout", "lapjax._brax"},
    {"lapjax.model"},
    {"lapjax.env"},
    {"lapjax.agents"},
    {"lapjax.train"},
    {"lapjax.report"},
    {"lapjax.runs"},
    {"lapjax.commands", "lapjax.bench", "lapjax.cli", "lapjax.__main__"},
]


def layer_of(module: str) -> int:
    parts = module.split(".")
    for depth in (2, 1):
        name = ".".join(parts[:depth])
        for i, layer in enumerate(LAYERS):
            if name in layer:
                return i
    raise AssertionError(f"{module}: in no layer of tests/test_layers.py")


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every lapjax import in ``path``, ``from lapjax.x import y``
    counted as ``lapjax.x.y`` when y is a module (so ``from lapjax import env`` is env's)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("lapjax")]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("lapjax"):
            for a in node.names:
                full = f"{node.module}.{a.name}"
                sub = PKG.parent / Path(*full.split("."))
                is_module = sub.with_suffix(".py").exists() or (sub / "__init__.py").exists()
                out.append((node.lineno, full if is_module else node.module))
    return out


def test_no_import_runs_up_a_layer():
    up = []
    for path in sorted(PKG.rglob("*.py")):
        me = module_name(path)
        mine = layer_of(me)
        if mine == 0 and me == "lapjax":  # the lazy public API may name any layer
            continue
        for line, target in imports(path):
            if layer_of(target) > mine:
                up.append(f"{path.relative_to(PKG.parent)}:{line}: {me} imports {target}")
    assert not up, "\n".join(up)


def test_the_root_holds_only_the_foundation_and_the_cli():
    root = sorted(p.stem for p in PKG.glob("*.py"))
    assert root == ["__init__", "__main__", "_brax", "cli", "errors", "jsonout"]
    subpackages = sorted(p.parent.name for p in PKG.glob("*/__init__.py"))
    assert subpackages == ["agents", "bench", "commands", "env", "model", "report", "runs",
                           "train"]


def test_the_checker_sees_an_upward_import(tmp_path):
    """The rule is not vacuous: a model module importing the driver is reported."""
    src = tmp_path / "x.py"
    src.write_text("def f():\n    from lapjax.runs import driver\n    from lapjax import errors\n")
    got = imports(src)
    assert got == [(2, "lapjax.runs.driver"), (3, "lapjax.errors")]
    assert layer_of("lapjax.runs.driver") > layer_of("lapjax.model.planner")


#: the agents package's modules the loop may use: the protocol, the registry and the
#: replay buffers (HER, ring) -- no agent
LOOP_MAY_IMPORT = {"lapjax.agents", "lapjax.agents.base", "lapjax.agents.registry",
                   "lapjax.agents.her", "lapjax.agents.replay"}


def test_the_training_loop_imports_no_agent_module():
    """lapjax/train/ (the loop, its settings and presets) reaches agents only through
    lapjax.agents.registry, so adding an agent edits nothing there."""
    bad = []
    for path in sorted((PKG / "train").rglob("*.py")):
        for line, mod in imports(path):
            if mod.startswith("lapjax.agents") and mod not in LOOP_MAY_IMPORT:
                bad.append(f"{path.relative_to(PKG.parent)}:{line}: {mod}")
    assert not bad, bad
    # the check sees real imports: program.py's of the registry
    assert any(m == "lapjax.agents.registry" for _, m in imports(PKG / "train" / "program.py"))
