"""`amr-tool precompile`: analyze's kernels compiled over the bundled reference log, and
simulate's over a short run."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from amr_tool.cli.main import main
from amr_tool.cli.precompile import REFERENCE_LOG


def test_precompile_runs_every_estimator_and_leaves_nothing_behind(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    assert REFERENCE_LOG.is_file()  # bundled with the package (a data file)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    from amr_tool.sim.control_compiled import CompiledStep

    steps = []
    step = CompiledStep.step
    monkeypatch.setattr(CompiledStep, "step", lambda self, *a: steps.append(1) or step(self, *a))
    main(["precompile"])
    out = capsys.readouterr().out
    # Every estimator ran, so every estimator's kernels went through numba's cache.
    for name in ("ekf", "com", "dissipative", "caster", "replay", "simulate"):
        assert name in out.split(" in ")[0], out
    # a closed-loop simulate ran its controller through the compiled step (0.1 s at 100 Hz)
    assert len(steps) == 11
    assert "skipped" not in out
    assert list(tmp_path.iterdir()) == []  # its temporary analysis is removed


def test_precompile_of_a_missing_log_is_an_input_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["precompile", "--log", "/no/such/log.mcap"])
    assert exc.value.code == 4
    assert "Traceback" not in capsys.readouterr().err
