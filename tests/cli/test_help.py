"""Every command answers --help, and the group answers --version."""

from __future__ import annotations

import pytest

from amr_tool import __version__
from amr_tool.cli.main import COMMANDS, cli, main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    main(["--version"])
    assert __version__ in capsys.readouterr().out


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.get_command(None, name) is not None, f"{name} is registered but not importable"  # type: ignore[arg-type]
    main([name, "--help"])
    out = capsys.readouterr().out
    assert f"Usage: amr-tool {name}" in out
    assert len(out.splitlines()) > 3


def test_unknown_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "No such command" in capsys.readouterr().err
