import os
import sys
import warnings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
os.environ.setdefault("MUJOCO_GL", "egl")
warnings.filterwarnings("ignore", message=".*is out of date.*")


def table_cells(line):
    """The cells of one row of a markdown table, stripped."""
    return [cell.strip() for cell in line.strip().strip("|").split(" | ")]


def assert_one_line_error(script, flags, message, **env):
    """Run a script with bad flags: it must exit non-zero with one line on stderr that contains `message`."""
    import subprocess

    result = subprocess.run(
        [sys.executable, "-W", "ignore", os.path.join(ROOT, script), *flags],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=dict(os.environ, **env),
    )
    assert result.returncode != 0 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.stderr


def assert_resumed_frames_per_second_are_its_own(run_dir, resumed_at):
    """charts/SPS of a resumed process counts the frames it played itself, not the run's total: every value logged
    after the resume is at most (frames since the resume) / (seconds since its event file opened), with 20% for the
    microseconds between opening the file and starting the clock."""
    import glob

    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
    from tensorboard.util.tensor_util import make_ndarray

    files = sorted(glob.glob(os.path.join(run_dir, "events.out.tfevents.*")), key=os.path.getmtime)
    events = list(EventFileLoader(files[-1]).Load())  # the resumed process's file
    opened = events[0].wall_time
    logged = [
        (e.step, e.wall_time, float(make_ndarray(value.tensor)) if value.HasField("tensor") else value.simple_value)
        for e in events
        for value in e.summary.value
        if value.tag == "charts/SPS"
    ]
    assert len(files) == 2 and logged, files
    for step, wall_time, sps in logged:
        assert step > resumed_at and sps <= 1.2 * (step - resumed_at) / (wall_time - opened) + 1, (step, sps)


def assert_scalars_as_uninterrupted(run_dir, whole_dir, resumed_at):
    """Every TensorBoard scalar of a resumed run, the ones logged at the checkpoint's own frame included, is the
    uninterrupted run's (step and value), wall-clock rates aside."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def scalars(folder):
        events = EventAccumulator(folder, size_guidance={"scalars": 0})
        events.Reload()
        return {
            tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"] if tag != "charts/SPS"
        }

    mine, theirs = scalars(run_dir), scalars(whole_dir)
    assert any(step == resumed_at for points in theirs.values() for step, _ in points)  # the case that can break
    assert mine.keys() == theirs.keys()
    for tag in theirs:
        assert mine[tag] == theirs[tag], tag


def assert_provenance_of_a_resumed_run(run_dir, script, resumed_at):
    """provenance.json: one record for the start and one for the resume, each with this checkout's commit, the
    script's digest, the installed versions and a digest of every installed package."""
    import hashlib
    import json
    import subprocess
    from importlib import metadata

    with open(os.path.join(run_dir, "provenance.json")) as f:
        records = json.load(f)
    assert [r["resumed_at_frame"] for r in records] == [None, resumed_at]
    head = subprocess.run(["git", "-C", ROOT, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    with open(os.path.join(ROOT, script), "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    for record in records:
        assert record["commit"] == (head or None) and isinstance(record["dirty"], bool) == bool(head)
        assert record["script"] == script and record["script_sha256"] == digest
        assert record["torch"] == metadata.version("torch") and record["numpy"] == metadata.version("numpy")
        assert record["mujoco"] == metadata.version("mujoco") and record["dm_control"] == metadata.version("dm_control")
        assert record["python"] == sys.version.split()[0] and record["threads"] >= 1 and record["cpu"]
        assert len(record["packages_sha256"]) == 64
    assert records[0]["packages_sha256"] == records[1]["packages_sha256"]  # the same venv


def kill_after_the_first_checkpoint(proc, log_dir) -> str:
    """SIGKILL `proc` as soon as a checkpoint.pt exists in one of `log_dir`'s run folders; returns that run folder."""
    import glob
    import signal
    import time

    found = []
    while not found:
        found = glob.glob(os.path.join(str(log_dir), "*", "checkpoint.pt"))
        assert proc.poll() is None, "the run ended before its first checkpoint"
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return os.path.dirname(found[0])


def offline_wandb_record(run_dir):
    """The bytes of the one offline wandb record under run_dir, once it is whole. wandb's run.finish() returns when
    the service has handled the exit record, but it closes the record file later, when it drops the run's stream
    (a one-way message): reading at once can find only the 7-byte header on a loaded machine. A script's exit tears
    the service down and waits for it (wandb's atexit hook); the test does the same before it reads."""
    import glob

    import wandb

    wandb.teardown()
    records = glob.glob(os.path.join(run_dir, "wandb", "offline-run-*", "run-*.wandb"))
    assert len(records) == 1, records
    with open(records[0], "rb") as f:
        return f.read()
