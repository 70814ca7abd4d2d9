"""The dependency rules of docs/ARCHITECTURE.md, checked on the source (AST, no imports)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("datasets", "sim", "estimators", "cli")

# subpackage -> subpackages of amr_tool it may import
ALLOWED = {
    "datasets": set(),
    "sim": {"datasets"},
    "estimators": {"datasets", "sim"},
    "cli": {"datasets", "sim", "estimators"},
}
# third-party library -> the only module(s) allowed to import it (a path ending in "/": the
# modules of that package)
EXCLUSIVE = {
    "pybullet": {"sim/world.py"},
    "pybullet_utils": {"sim/world.py"},
    "rerun": {"datasets/rerun_recording.py"},
    "mcap": {"datasets/mcap/"},
    "mcap_ros2": {"datasets/mcap/"},
}


def _modules() -> list[Path]:
    return sorted(p for sub in SUBPACKAGES for p in (ROOT / sub).rglob("*.py"))


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _exclusive_to(rel: Path, places: set[str]) -> bool:
    """`rel` is one of `places`, or a module of a package among them ("dir/")."""
    path = rel.as_posix()
    return any(path == p or (p.endswith("/") and path.startswith(p)) for p in places)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_dependencies_point_one_way(path: Path) -> None:
    rel = path.relative_to(ROOT)
    sub = rel.parts[0]
    for name in _imports(path):
        parts = name.split(".")
        if parts[0] == "amr_tool" and len(parts) > 1 and parts[1] in SUBPACKAGES:
            assert parts[1] == sub or parts[1] in ALLOWED[sub], f"{rel} imports {name}"
        if parts[0] == "click":
            assert sub == "cli", f"{rel} imports click; only cli/ may"
        if parts[0] in EXCLUSIVE:
            assert _exclusive_to(rel, EXCLUSIVE[parts[0]]), f"{rel} imports {parts[0]}"


def test_no_generic_top_level_modules_are_installed() -> None:
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert 'package-dir = { "amr_tool" = "." }' in text
    import amr_tool.datasets

    assert Path(amr_tool.datasets.__file__).parent == ROOT / "datasets"
