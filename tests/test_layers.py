"""The floors (docs/design.md, "Floors"): every module imports only from floors below its
own, lazy (function-level) imports included.  Packages that share a floor never import each
other (the estimator runs on real boards' data and must not know the simulator)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# package -> floor, from the bottom up; the order is written once, here and in docs/design.md
FLOORS = {
    "lighthouse": 1,
    "twin": 2, "estimator": 2,
    "evaluation": 3, "visualisation": 3,
    "experiments": 4,
    "lhtwin": 5,
}


def _imports(path: Path, package: str):
    """(line, imported top-level package) for every import in the file, nested ones too."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            if node.level:          # relative: stays inside its own package
                yield node.lineno, package
            elif node.module:
                yield node.lineno, node.module.split(".")[0]


def violations(root: Path = ROOT) -> list[str]:
    found = []
    for package, floor in FLOORS.items():
        for path in sorted((root / package).rglob("*.py")):
            for line, target in _imports(path, package):
                if target == package or target not in FLOORS:
                    continue
                if FLOORS[target] >= floor:
                    found.append(f"{path.relative_to(root)}:{line}: {package} (floor {floor}) "
                                 f"imports {target} (floor {FLOORS[target]})")
    return found


def test_every_package_has_a_floor():
    on_disk = {p.parent.name for p in ROOT.glob("*/__init__.py")}
    assert on_disk <= set(FLOORS), f"packages without a floor: {sorted(on_disk - set(FLOORS))}"


def test_imports_only_go_down():
    found = violations()
    assert not found, f"{len(found)} imports go up or across a floor:\n" + "\n".join(found)


def test_the_walk_sees_lazy_and_relative_imports(tmp_path):
    # a mis-layered tree must fail: a lazy import from the base up to the CLI
    (tmp_path / "lighthouse").mkdir()
    (tmp_path / "lighthouse" / "x.py").write_text("def f():\n    from lhtwin import cli\n")
    (tmp_path / "twin").mkdir()
    (tmp_path / "twin" / "y.py").write_text("import estimator.api\nfrom . import z\n")
    found = violations(tmp_path)
    assert found == ["lighthouse/x.py:2: lighthouse (floor 1) imports lhtwin (floor 5)",
                     "twin/y.py:1: twin (floor 2) imports estimator (floor 2)"]
