"""The layout numbers of the package (issue 42): modules at the package root, the longest
files, the longest functions (docstrings included) and the functions with more than 8
parameters (``self``/``cls`` not counted; ``*args`` and ``**kwargs`` count one each).

Run from the repository root:

    python benchmarks/layout_numbers.py [--list]

Exit 0 when every goal holds: at most 8 root modules besides ``__init__``, no file over 600
lines, no function over 80 lines, at most 15 functions with more than 8 parameters. (Import
circles are checked by ``tests/test_domains.py``.)
"""

import ast
import pathlib
import sys


def numbers(pkg: pathlib.Path):
    files = sorted(p for p in pkg.rglob("*.py") if "__pycache__" not in p.parts)
    root = [p for p in pkg.glob("*.py") if p.name != "__init__.py"]
    sizes = sorted(((len(p.read_text().splitlines()), str(p.relative_to(pkg))) for p in files), reverse=True)
    funcs, many = [], []
    for p in files:
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                where = f"{p.relative_to(pkg)}:{node.name}"
                funcs.append((node.end_lineno - node.lineno + 1, where))
                a = node.args
                n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
                if a.args and a.args[0].arg in ("self", "cls"):
                    n -= 1
                if n > 8:
                    many.append((n, where))
    return root, sizes, sorted(funcs, reverse=True), sorted(many, reverse=True)


def main():
    root, sizes, funcs, many = numbers(pathlib.Path("activesolid_jax"))
    checks = [
        (len(root) <= 8, f"modules at the package root besides __init__: {len(root)} (goal <= 8)"),
        (sizes[0][0] <= 600, f"largest file: {sizes[0][1]} {sizes[0][0]} lines (goal <= 600)"),
        (funcs[0][0] <= 80, f"longest function: {funcs[0][1]} {funcs[0][0]} lines (goal <= 80); "
                            f"{sum(1 for n, _ in funcs if n > 80)} over 80"),
        (len(many) <= 15, f"functions with more than 8 parameters: {len(many)} of {len(funcs)} (goal <= 15)"),
    ]
    for ok, text in checks:
        print(("ok   " if ok else "FAIL ") + text)
    if "--list" in sys.argv:
        for n, where in many:
            print(f"  {n:2d} parameters: {where}")
    return 0 if all(ok for ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
