"""The package's shape: imports run one way (no circle), and modules stay a readable size.

The import graph is read from the source (every ``from .x import`` and ``import vswarm_train.x``,
at module level or inside a function), so a lazy import cannot hide a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "vswarm_train"
# Modules allowed over 500 lines: one job that reads better whole.
LONG_MODULES = {
    # the synthetic world: camera path, scene, drone, distractors and the writers that render it
    "synth": 600,
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(p for p in parts if p != "__init__")


def imports_of(path: Path) -> set[str]:
    """The package modules ``path`` imports (relative or absolute)."""
    here = module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join([*base, *(node.module.split(".") if node.module else [])])
            elif node.module and node.module.startswith("vswarm_train"):
                target = node.module.removeprefix("vswarm_train").lstrip(".")
            else:
                continue
            names = [a.name for a in node.names]
            for name in names:  # `from . import terminal` imports a module
                candidate = f"{target}.{name}" if target else name
                if (PACKAGE / (candidate.replace(".", "/") + ".py")).exists():
                    found.add(candidate)
                    break
            else:
                found.add(target)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("vswarm_train."):
                    found.add(alias.name.removeprefix("vswarm_train."))
    return {m for m in found if m and m != module_name(path)}


def import_graph() -> dict[str, set[str]]:
    return {module_name(p): imports_of(p) for p in PACKAGE.rglob("*.py")}


def test_imports_form_no_circle():
    graph = import_graph()
    assert "label.labeller" in graph["label.autolabel"]  # the reader sees relative imports
    state: dict[str, str] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for target in sorted(graph.get(module, ())):
            if state.get(target) == "open":
                cycle = [*path[path.index(target) :], target] if target in path else [target]
                raise AssertionError(f"import circle: {' -> '.join(cycle)}")
            if target not in state:
                visit(target, [*path, target])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])


def test_the_library_never_imports_the_command_line():
    """Data flows one way: the CLI (cli, options, terminal) calls the library, never back."""
    front = {
        "cli",
        "cli_label",
        "cli_review",
        "cli_swarm",
        "options",
        "terminal",
        "__main__",
        "demo",
    }
    for module, targets in import_graph().items():
        if module not in front:
            assert not targets & front, f"{module} imports {sorted(targets & front)}"


def test_modules_stay_a_readable_size():
    for path in PACKAGE.rglob("*.py"):
        lines = len(path.read_text().splitlines())
        limit = LONG_MODULES.get(module_name(path), 500)
        assert lines <= limit, f"{path.relative_to(PACKAGE)}: {lines} lines (limit {limit})"
    assert len((PACKAGE / "cli.py").read_text().splitlines()) < 400
