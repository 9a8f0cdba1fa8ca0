"""The scripts' layout as a reader meets it: the run machinery below the ruler, in parts a reader can name, none
longer than a screen and a half (issue 52: at most 80 lines each, formatted)."""

import ast
import os

import pytest

from conftest import ROOT

RULER = "# ---------------------------------------------------------------- run machinery"
PARTS = ("Checkpoints", "Guard", "Logs", "Evaluations", "RunMachinery")


@pytest.mark.parametrize("script", ["erltd_continuous.py", "erltd_drq_pixels.py"])
def test_the_run_machinery_is_in_named_parts_below_the_ruler_none_over_80_lines(script):
    source = open(os.path.join(ROOT, script)).read()
    ruler = source.splitlines().index(RULER) + 1
    classes = {node.name: node for node in ast.parse(source).body if isinstance(node, ast.ClassDef)}
    for name in PARTS:
        part = classes[name]
        assert part.lineno > ruler, f"{script}: {name} above the ruler"
        assert part.end_lineno - part.lineno + 1 <= 80, f"{script}: {name} is {part.end_lineno - part.lineno + 1} lines"
