"""The CLI check the untrusted-input tests share: exit code 2 and one line, no traceback."""

from __future__ import annotations

import pytest


def one_line_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``pcf ARGS``; assert it exits with 2 and one line on stderr; return that line."""
    from pcframework.cli import main

    with pytest.raises(SystemExit) as info:
        main(args)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err
    return err
