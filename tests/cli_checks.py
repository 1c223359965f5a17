"""Checks shared by the tests of the commands' bad-input handling."""

from __future__ import annotations

import subprocess


def one_error_line(res: subprocess.CompletedProcess[str], command: str, *named: str) -> str:
    """Exit 2, nothing on stdout, stderr exactly one line: ``<command>: error: …``,
    naming every text of ``named``; that line."""
    assert res.returncode == 2, res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"{command}: error: "), lines[0]
    for text in named:
        assert text in lines[0], lines[0]
    assert res.stdout == ""
    return lines[0]
