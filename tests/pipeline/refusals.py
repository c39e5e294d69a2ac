"""The check the CLI tests share: a command refused in one line, with the usage status."""

from __future__ import annotations

import pytest

from reverie.pipeline import cli


def refused(capsys, argv: list[str]) -> str:
    """Run ``reverie ARGV``, check that it is refused with status 2, return its stderr line."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == cli.USAGE_ERROR
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]
