"""Shared inputs of the robustness tests: the kit module, loaded by path (tests are no package)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

HERE = Path(__file__).resolve().parent


def load_kit() -> ModuleType:
    """tests/robustness/kit.py as module `amr_robustness_kit` (one instance per process)."""
    name = "amr_robustness_kit"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, HERE / "kit.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.fixture(scope="session")
def kit() -> ModuleType:
    return load_kit()


@pytest.fixture(scope="session")
def tiny_log(tmp_path_factory: pytest.TempPathFactory, kit: ModuleType) -> bytes:
    """The bytes of a few-kB log (IMU + joint states, 0.05 s chunks)."""
    path = tmp_path_factory.mktemp("tiny") / "tiny.mcap"
    return bytes(kit.write_tiny_log(path).read_bytes())
