import os
import sys
import warnings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
os.environ.setdefault("MUJOCO_GL", "egl")
warnings.filterwarnings("ignore", message=".*is out of date.*")


def assert_one_line_error(script, flags, message, **env):
    """Run a script with bad flags: it must exit non-zero with one line on stderr that contains `message`."""
    import subprocess

    result = subprocess.run([sys.executable, "-W", "ignore", os.path.join(ROOT, script), *flags], capture_output=True,
                            text=True, timeout=120, cwd=ROOT, env=dict(os.environ, **env))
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
    logged = [(e.step, e.wall_time, float(make_ndarray(value.tensor)) if value.HasField("tensor") else value.simple_value)
              for e in events for value in e.summary.value if value.tag == "charts/SPS"]
    assert len(files) == 2 and logged, files
    for step, wall_time, sps in logged:
        assert step > resumed_at and sps <= 1.2 * (step - resumed_at) / (wall_time - opened) + 1, (step, sps)
