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
