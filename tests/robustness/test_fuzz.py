"""Hypothesis byte mutations of real logs (flip, set, truncate, delete, duplicate, splice,
record-length and zeroed ranges): reading a mutant never raises anything but `AmrToolError`.

Bounded and derandomised for CI; tests/fuzz/campaign.py runs the same property 100 k times.
"""

from __future__ import annotations

import functools
import importlib.util
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

MUTATE = Path(__file__).resolve().parents[1] / "fuzz" / "mutate.py"


def _load() -> ModuleType:
    name = "amr_fuzz_mutate"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, MUTATE)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


mutate = _load()
SEEDS = ("zstd", "plain_nocrc", "unchunked", "generic", "foreign")
op = st.tuples(
    st.integers(0, len(mutate.KINDS) - 1),
    st.integers(0, 1 << 31),
    st.integers(0, 1 << 31),
    st.integers(0, 1 << 62),
)


@functools.cache
def _seeds() -> dict[str, bytes]:
    with tempfile.TemporaryDirectory(prefix="amr-fuzz-seeds-") as d:
        return mutate.seed_logs(Path(d))  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def seeds() -> dict[str, bytes]:
    return _seeds()


def test_seed_logs_read_clean(seeds: dict[str, bytes], tmp_path: Path) -> None:
    """The unmutated seeds read without damage (so a mutant's damage is the mutation's)."""
    from amr_tool.datasets.mcap import read_log
    from amr_tool.errors import LogReadError

    for name in SEEDS:
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(seeds[name])
        if name == "foreign":
            with pytest.raises(LogReadError):
                read_log(path)
            continue
        log = read_log(path)
        assert not log.damaged and not log.warnings, (name, log.warnings)
        assert sum(len(t) for t in log.topics.values()) > 10, name


@pytest.mark.parametrize("seed_name", SEEDS)
@settings(
    max_examples=120,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(ops=st.lists(op, min_size=1, max_size=4), other=st.sampled_from(SEEDS))
def test_mutated_logs_raise_only_tool_errors(
    seed_name: str, ops: list[tuple[int, int, int, int]], other: str, tmp_path: Path
) -> None:
    seeds = _seeds()  # not a fixture argument: hypothesis would print its 90 kB repr
    data = mutate.apply(seeds[seed_name], ops, seeds[other])
    mutate.check_mutant(tmp_path / "mutant.mcap", data)()
