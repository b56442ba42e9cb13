"""The console script's own flags."""

from __future__ import annotations

from importlib.metadata import version

import pytest
from progvlm.common import cli


def test_version_flag_prints_the_installed_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"progvlm {version('progvlm')}"


def test_unknown_command_names_the_available_ones(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["no-such-command"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'no-such-command'" in err and "sim" in err and "cloud" in err
