"""The repository is formatted and linted as ruff.toml says (CleanRL's checks: black at 127 columns, import order,
pyupgrade, unused names, pyflakes): a drifted line fails CI. Fix with `ruff format . && ruff check --fix .`."""

import subprocess
import sys

import pytest

from conftest import ROOT


@pytest.mark.parametrize("check", [["format", "--check", "--diff"], ["check"]], ids=["format", "lint"])
def test_the_code_is_as_ruff_formats_and_lints_it(check):
    result = subprocess.run([sys.executable, "-m", "ruff", *check, "."], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
