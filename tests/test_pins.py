"""The pinned set (requirements.txt, benchmark/requirements.txt, torch in .ci/run and the README) is what is installed:
results were made with these versions, and a run on others says so here first."""

import os
import re
from importlib import metadata

from conftest import ROOT


def pins(path):
    """(name, version) of every `name==version` line of a requirements file."""
    with open(os.path.join(ROOT, path)) as f:
        return [tuple(m.groups()) for m in (re.match(r"([A-Za-z0-9_.\-]+)==(\S+)", line) for line in f) if m]


def installed(name):
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def test_every_pinned_package_is_installed_at_its_pin():
    listed = pins("requirements.txt") + pins("benchmark/requirements.txt")
    assert len(listed) > 80 and not any(name.lower() == "torch" for name, _ in listed)  # torch: installed first
    wrong = [f"{name}=={version} (installed: {installed(name)})" for name, version in listed if installed(name) != version]
    assert not wrong, (
        "installed versions differ from the pins; install with the README's commands, or read "
        "'Looser versions' there: " + ", ".join(wrong)
    )


def test_torch_is_the_version_that_ci_and_the_readme_install_first():
    with open(os.path.join(ROOT, ".ci", "run")) as f:
        ci = re.findall(r"torch==([\d.]+)", f.read())
    with open(os.path.join(ROOT, "README.md")) as f:
        readme = set(re.findall(r"pip install torch==([\d.]+)", f.read()))
    assert len(set(ci)) == 1 and readme == set(ci)
    assert installed("torch").split("+")[0] == ci[0], f"torch {installed('torch')} is not the pinned {ci[0]}"


def test_drq_codes_venv_is_pinned_with_our_physics_and_renderer():
    """DrQ's own venv (benchmark/drq-requirements.txt) is pinned whole, and steps and renders with our MuJoCo,
    dm_control, gymnasium and numpy: pixels-100k compares the two codes, not two stacks."""
    with open(os.path.join(ROOT, "benchmark", "drq-requirements.txt")) as f:
        lines = [line.strip() for line in f if line.strip() and not line.startswith("#")]
    theirs, ours = dict(pins("benchmark/drq-requirements.txt")), dict(pins("requirements.txt"))
    assert len(theirs) == len(lines) > 40 and "torch" not in theirs  # every line pinned; torch installed first
    differ = [
        f"{name}: {theirs.get(name)} against ours {ours[name]}"
        for name in ("dm_control", "mujoco", "mujoco-core", "gymnasium", "numpy", "labmaze")
        if theirs.get(name) != ours[name]
    ]
    assert not differ, "DrQ's venv and ours differ in " + ", ".join(differ)
