"""Copies of the scripts, as a copy-and-modify researcher makes them. A script copied under another name is itself:
its checkpoints, its resume line and its provenance name the copy, and the printed resume line resumes it. A research
change on a copy (a backup, a backup with its own flag, a mutation operator) is a few places above the ruler, is
listed in --help, and runs, stops and resumes exactly. Both scripts."""

import difflib
import glob
import importlib.util
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch
import tyro

from conftest import kill_after_the_first_checkpoint

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = [
    "--buffer-size",
    "5000",
    "--actor-hidden",
    "16",
    "--critic-hidden",
    "16",
    "--num-q",
    "3",
    "--pop-size",
    "2",
    "--distill-steps",
    "1",
    "--eval-freq",
    "0",
    "--print-freq",
    "0",
    "--checkpoint-freq",
    "0",
    "--threads",
    "1",
    "--no-cuda",
    "--total-timesteps",
    "100000",
]
SCRIPTS = {
    "erltd_continuous.py": [
        "--learning-starts",
        "400",
        "--batch-size",
        "32",
        "--critic-layers",
        "1",
        "--distill-batch-size",
        "16",
        "--bias-eval-freq",
        "0",
    ],
    "erltd_drq_pixels.py": [
        "--env-id",
        "cartpole-swingup",
        "--learning-starts",
        "800",
        "--image-size",
        "48",
        "--batch-size",
        "8",
        "--feature-dim",
        "8",
        "--distill-batch-size",
        "4",
        "--fast-render",
    ],
}


def run(folder, words):
    return subprocess.Popen(
        [sys.executable, "-W", "ignore", *words], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=folder
    )


@pytest.mark.parametrize("original", SCRIPTS)
def test_a_copy_under_another_name_checkpoints_says_and_resumes_as_itself(tmp_path, original):
    shutil.copy(os.path.join(ROOT, original), tmp_path / "my_variant.py")  # alone, outside the checkout
    proc = run(tmp_path, ["my_variant.py", *SMALL, *SCRIPTS[original], "--log-dir", "runs"])
    while not glob.glob(str(tmp_path / "runs" / "*" / "events.*")):
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.05)
    time.sleep(3)  # into the run
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    [line] = [l for l in err.splitlines() if l.startswith("interrupted at frame ")]
    command = shlex.split(line.split("resume with: ")[1])
    assert command[:3] == ["python", "my_variant.py", "--resume"], line
    run_dir = tmp_path / command[3]
    ckpt = torch.load(run_dir / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["script"] == "my_variant.py"
    frames = ckpt["loop"]["frames"]
    resumed = run(tmp_path, [*command[1:], "--total-timesteps", str(frames + 100)])  # the printed line, as a user
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    summary = json.loads(next(l for l in out.splitlines() if l.startswith("summary "))[len("summary ") :])
    assert frames + 100 <= summary["frames"] < frames + 200  # pixels: whole action repeats
    records = json.load(open(run_dir / "provenance.json"))
    assert [r["script"] for r in records] == ["my_variant.py"] * 2 and records[1]["resumed_at_frame"] == frames
    # the original refuses the copy's checkpoint in one line that names the copy
    refused = run(ROOT, [original, "--resume", str(run_dir)])
    _, err = refused.communicate(timeout=120)
    assert refused.returncode != 0 and "Traceback" not in err and "checkpoint of my_variant.py" in err, err


# ---------------------------------------------------------------- a research change in one place
# Each change is edits of the script's text as a researcher types them: at a place, new lines before or after its
# anchor, or the anchor replaced.
ANCHORS = {  # place: (anchor, how)
    "args": ('    """critics drawn at random for the min of `--backup redq`"""\n', "after"),
    "backup function": ("# --backup: V(s') before the entropy bonus", "before"),
    "backup entry": ('"redq": redq_backup}', "replace"),
    "mutation function": ("class Mutation(NamedTuple):", "before"),
    "mutation entry": ('    "none": Mutation(None, distills=True),', "before"),
}
MEDIAN = {
    "backup function": '''def median_backup(q_next, sigma, history_std, args, subset):
    """The ensemble median: one critic's outlier does not move it."""
    return q_next.median(0).values, torch.zeros_like(sigma)


''',
    "backup entry": '"redq": redq_backup, "median": median_backup}',
}
QUANTILE = {
    "args": '''    backup_quantile: Annotated[float, Range(0.0, 1.0)] = 0.5
    """the q of --backup quantile"""
''',
    "backup function": '''def quantile_backup(q_next, sigma, history_std, args, subset):
    """The q-quantile of the K target values, q = --backup-quantile."""
    return torch.quantile(q_next, args.backup_quantile, dim=0), torch.zeros_like(sigma)


''',
    "backup entry": '"redq": redq_backup, "quantile": quantile_backup}',
}
SIGN = {
    "mutation function": '''def sign_delta(w, g, scale):
    """Sign mutation: W -= scale sign(g) |W|, a step against the sign of the distillation's gradient."""
    return -scale * torch.sign(g) * w.abs()


''',
    "mutation entry": '    "sign": Mutation(sign_delta, distills=True),\n',
}
CHANGES = {  # name: (edits, the flags that use it, the most hunks it may take, a phrase of its --help line)
    "median-backup": (MEDIAN, ["--backup", "median"], 2, "median: The ensemble median"),
    "quantile-backup": (QUANTILE, ["--backup", "quantile", "--backup-quantile", "0.25"], 3, "quantile: The q-quantile"),
    "sign-mutation": (SIGN, ["--mutation", "sign"], 4, "sign: Sign mutation"),
}
RUN = ["--total-timesteps", "1000", "--checkpoint-freq", "500", "--eval-freq", "250", "--eval-episodes", "2"]


def changed_copy(folder, original, edits):
    """The script with `edits` applied, saved in `folder` as my_research.py; returns its path and its hunks (first
    line, in the original, of each changed block)."""
    text = open(os.path.join(ROOT, original)).read()
    new = text
    for place, replacement in edits.items():
        anchor, how = ANCHORS[place]
        assert new.count(anchor) == 1, (original, place)
        placed = {"before": replacement + anchor, "after": anchor + replacement, "replace": replacement}[how]
        new = new.replace(anchor, placed)
    path = os.path.join(folder, "my_research.py")
    with open(path, "w") as f:
        f.write(new)
    diff = difflib.unified_diff(text.splitlines(), new.splitlines(), n=0, lineterm="")
    hunks = [int(line.split()[1][1:].split(",")[0]) for line in diff if line.startswith("@@")]
    return path, hunks, text.splitlines().index(next(l for l in text.splitlines() if "-- run machinery" in l)) + 1


def help_text(path, capsys, monkeypatch):
    """The copy's --help, as its own tyro.cli prints it, on one line (the copy imported, not run)."""
    monkeypatch.setenv("COLUMNS", "400")
    spec = importlib.util.spec_from_file_location(f"my_research_{abs(hash(path))}", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # its dataclass resolves the lazy annotations there
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit):
        tyro.cli(module.Args, args=["--help"])
    return " ".join(capsys.readouterr().out.replace("│", " ").split())


def summary_of(stdout):
    return json.loads(next(l for l in stdout.splitlines() if l.startswith("summary "))[len("summary ") :])


@pytest.mark.parametrize("original", SCRIPTS)
@pytest.mark.parametrize("change", CHANGES)
def test_a_research_change_is_a_few_places_above_the_ruler_and_listed_in_help(tmp_path, original, change, capsys, monkeypatch):
    edits, _, most_hunks, listed = CHANGES[change]
    path, hunks, ruler = changed_copy(tmp_path, original, edits)
    assert 0 < len(hunks) <= most_hunks and all(line < ruler for line in hunks), (hunks, ruler)
    assert listed in help_text(path, capsys, monkeypatch)


@pytest.mark.parametrize("change", CHANGES)
def test_a_research_change_runs_stops_and_resumes_exactly(tmp_path, change):
    """On the state script (a pixel copy's run is a minute here; its resume of added state is tested in
    test_erltd_continuous.py): killed after its first checkpoint and resumed, the copy ends as its uninterrupted run."""
    original = "erltd_continuous.py"
    edits, flags, _, _ = CHANGES[change]
    path, _, _ = changed_copy(tmp_path, original, edits)
    words = [path, *SMALL, *SCRIPTS[original], *RUN, *flags]
    whole = run(tmp_path, [*words, "--log-dir", "whole"])
    killed = run(tmp_path, [*words, "--log-dir", "killed"])  # beside it: each is one core's work
    run_dir = kill_after_the_first_checkpoint(killed, tmp_path / "killed")
    resumed = run(tmp_path, [path, "--resume", run_dir])
    (out, err), (whole_out, whole_err) = resumed.communicate(timeout=300), whole.communicate(timeout=300)
    assert resumed.returncode == 0 and whole.returncode == 0, err + whole_err
    summary, reference = summary_of(out), summary_of(whole_out)
    assert summary["eval_history"] == reference["eval_history"] and summary["updates"] == reference["updates"]
    assert summary["frames"] == reference["frames"] >= 1000


@pytest.mark.parametrize("original", SCRIPTS)
def test_a_research_flag_without_its_range_is_refused_at_start_in_one_line(tmp_path, original):
    unranged = {**QUANTILE, "args": QUANTILE["args"].replace("Annotated[float, Range(0.0, 1.0)]", "float")}
    path, _, _ = changed_copy(tmp_path, original, unranged)
    result = subprocess.run(
        [sys.executable, "-W", "ignore", path, *SMALL, *SCRIPTS[original], "--backup", "quantile"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    lines = [l for l in result.stderr.splitlines() if l.strip() and "deprecation" not in l.lower()]
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr
    assert len(lines) == 1 and "--backup-quantile has no legal range: write it beside the flag in Args" in lines[0]
