"""The longest functions of the package, by lines and by parameters: a readability check.

    .venv/bin/python bench/longest_functions.py            # the ten longest
    .venv/bin/python bench/longest_functions.py --top 20 --root OTHER/vswarm_train

Reads the source with ``ast`` (nothing is imported): each function's or method's length is
``end_lineno - lineno + 1`` of its ``def`` including the docstring, and its parameters are
every positional, keyword-only and ``*args``/``**kwargs`` one but ``self``/``cls``.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "vswarm_train"


def functions(root: Path) -> list[tuple[int, int, str]]:
    """(lines, parameters, "module.py:name") of every function under ``root``."""
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                a = node.args
                names = [p.arg for p in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
                names += [p.arg for p in (a.vararg, a.kwarg) if p is not None]
                params = len([n for n in names if n not in ("self", "cls")])
                where = f"{path.relative_to(root.parent).as_posix()}:{node.name}"
                found.append((node.end_lineno - node.lineno + 1, params, where))
    return sorted(found, reverse=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=10, help="how many to list")
    parser.add_argument("--root", type=Path, default=PACKAGE, help="the package folder")
    args = parser.parse_args()
    print("| lines | parameters | function |\n|---|---|---|")
    for lines, params, where in functions(args.root)[: args.top]:
        print(f"| {lines} | {params} | `{where}` |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
