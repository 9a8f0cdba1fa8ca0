"""A script copied under another name, as a copy-and-modify user saves it, is itself: its checkpoints, its resume
line and its provenance name the copy, and the printed resume line resumes it. Both scripts."""

import glob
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
