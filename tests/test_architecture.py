"""The dependency rules of docs/ARCHITECTURE.md, checked on the source (AST) and, for the
world, on what importing a module loads."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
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


def _exclusive_to(rel: Path, places: set[str]) -> bool:
    """`rel` is one of `places`, or a module of a package among them ("dir/")."""
    path = rel.as_posix()
    return any(path == p or (p.endswith("/") and path.startswith(p)) for p in places)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_dependencies_point_one_way(path: Path) -> None:
    rel = path.relative_to(ROOT)
    sub = rel.parts[0]
    for name in _imported_modules(path):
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


# --- the world stays out of the estimators and of sim's pure model and controller ----------

WORLD = ("amr_tool.sim.world", "amr_tool.sim.run", "amr_tool.sim.sensors", "amr_tool.sim.urdf")
WORLD_LIBRARIES = ("pybullet", "pybullet_utils")
# sim modules that estimators build on: the model, the controller and what they read.
PURE_SIM = ("model", "control", "control_compiled", "fuzzy", "reference", "replay_inputs")


def _imported_modules(path: Path) -> set[str]:
    """Every module an `import` names, at any depth of the file (lazy imports too); for
    `from package import name` both the package and package.name (name may be a module)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def _loads_world(name: str) -> bool:
    return name in WORLD or name.split(".")[0] in WORLD_LIBRARIES


def _dotted(path: Path) -> str:
    return "amr_tool." + ".".join(path.relative_to(ROOT).with_suffix("").parts)


def _pure_modules() -> list[Path]:
    estimators = sorted((ROOT / "estimators").rglob("*.py"))
    return estimators + [ROOT / "sim" / f"{name}.py" for name in PURE_SIM]


@pytest.mark.parametrize("path", _pure_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_estimators_and_pure_sim_never_import_the_world(path: Path) -> None:
    found = sorted(n for n in _imported_modules(path) if _loads_world(n))
    assert not found, f"{path.relative_to(ROOT)} imports {found}"


def test_estimators_and_pure_sim_load_no_world_transitively() -> None:
    """Import every estimators module and sim's pure modules in a fresh interpreter: none
    may bring in the world (through another module), not even pybullet's import."""
    modules = [_dotted(p) for p in _pure_modules() if p.name != "__init__.py"]
    script = f"""
import importlib, json, sys
world = {list(WORLD)!r}
libraries = {list(WORLD_LIBRARIES)!r}
offenders = {{}}
for name in {modules!r}:
    importlib.import_module(name)
    loaded = [m for m in sys.modules if m in world or m.split(".")[0] in libraries]
    if loaded:
        offenders[name] = sorted(loaded)
        break
print(json.dumps(offenders))
"""
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=300
    )
    offenders = json.loads(done.stdout.strip().splitlines()[-1])
    assert offenders == {}, f"importing these loads the world: {offenders}"


# --- commands ------------------------------------------------------------------------------


def _command_modules() -> set[str]:
    """cli modules holding a command: those of `amr-tool`'s subcommands and the maintainer's
    `python -m amr_tool.cli.reference`. The other cli modules (main, options, ...) are not
    commands."""
    from amr_tool.cli.main import COMMANDS

    return {module for module, _, _ in COMMANDS.values()} | {"amr_tool.cli.reference"}


@pytest.mark.parametrize("module", sorted(_command_modules()))
def test_no_command_module_imports_another(module: str) -> None:
    path = ROOT / Path(*module.split(".")[1:]).with_suffix(".py")
    others = _command_modules() - {module}
    found = sorted(_imported_modules(path) & others)
    assert not found, f"{module} imports the command module(s) {found}; share code below cli "
    "or in a non-command cli module (cli/options.py for options)"


@pytest.mark.parametrize(
    "path",
    sorted(p for p in (ROOT / "cli").glob("*.py") if _dotted(p) not in _command_modules()),
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_no_shared_cli_module_imports_a_command(path: Path) -> None:
    """A non-command cli module importing a command would let commands reach each other
    through it (`cli/main.py` finds the commands by name, importing none)."""
    found = sorted(_imported_modules(path) & _command_modules())
    assert not found, f"{path.relative_to(ROOT)} imports the command module(s) {found}"
