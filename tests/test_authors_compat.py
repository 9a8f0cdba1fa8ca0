"""benchmark/authors_compat.py (the authors' code on gymnasium) and the variant `authors` of benchmark/run.py, on a
stand-in checkout that calls the same gym API, Parameters and logger as their run_re2.py."""

import logging
import os
import sys
import textwrap

import gymnasium
import numpy as np
import pytest

from conftest import ROOT

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import authors_compat  # noqa: E402
import run  # noqa: E402


def test_old_gym_api_seeds_the_first_reset_and_steps_past_the_end_as_gym_did():
    env = authors_compat.gym_module().make("Hopper-v4", max_episode_steps=3)
    env.seed(5)
    first = env.reset()
    np.testing.assert_array_equal(first, gymnasium.make("Hopper-v4").reset(seed=5)[0])
    assert env._max_episode_steps == 3
    zero = np.zeros(3)
    steps = [env.step(zero) for _ in range(3)]
    assert all(len(s) == 4 for s in steps) and [s[2] for s in steps] == [False, False, True]
    assert steps[-1][3]["TimeLimit.truncated"]
    assert env.step(zero)[2]  # their test episode leaves the training env ended; stepping it is allowed
    assert not np.array_equal(env.reset(), first)  # later resets are not reseeded
    env.seed(5)
    samples = [env.action_space.sample() for _ in range(2)]
    env.seed(5)
    np.testing.assert_array_equal(samples, [env.action_space.sample() for _ in range(2)])


STAND_IN = textwrap.dedent('''
    """Stand-in for run_re2.py: the same gym calls, Parameters and logger; logs a test line every 2 steps."""
    import argparse, logging, sys
    import gym
    from parameters import Parameters
    parser = argparse.ArgumentParser()
    parser.add_argument("-env", default="Swimmer-v2")
    parser.add_argument("-seed", type=int, default=7)
    parameters = Parameters(parser)
    env = gym.make(parameters.env_name)
    env.seed(parameters.seed)
    log = logging.getLogger("reward_file.log")
    log.setLevel(logging.INFO)
    log.addHandler(logging.StreamHandler(sys.stdout))
    env.reset()
    frames = 0
    while frames <= parameters.num_frames:
        frames += 1
        env.step(env.action_space.sample())
        if frames % 2 == 0:
            log.info("evaluate_num \\t{}, the ep_r is \\t{}, env is \\t{}".format(frames // 2, 10.0 * frames,
                                                                              parameters.env_name))
''')
PARAMETERS = textwrap.dedent("""
    class Parameters:
        def __init__(self, cla, init=True):
            cla = cla.parse_args()
            self.env_name, self.seed = cla.env, cla.seed
            self.num_frames = 1000000
""")


@pytest.fixture
def stand_in_checkout(tmp_path, monkeypatch):
    folder = tmp_path / "ERL-TD"
    folder.mkdir()
    (folder / "run_re2.py").write_text(STAND_IN)
    (folder / "parameters.py").write_text(PARAMETERS)
    for name in ("gym", "parameters"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.setattr(sys, "argv", list(sys.argv))
    yield folder
    for name in ("gym", "parameters"):
        sys.modules.pop(name, None)
    for handler in list(logging.getLogger().handlers):
        if isinstance(handler, authors_compat.TestReturnToTensorBoard):
            logging.getLogger().removeHandler(handler)


def test_their_test_lines_become_eval_rl_return_at_their_frames_within_the_budget(stand_in_checkout, tmp_path, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    monkeypatch.setattr(authors_compat, "numpy_major", lambda: 1)
    monkeypatch.chdir(tmp_path)
    authors_compat.main(["--authors-dir", str(stand_in_checkout), "--total-timesteps", "7", "--", "-env=Hopper-v4", "-seed=3"])
    runs = os.listdir(tmp_path / "runs")
    assert len(runs) == 1 and runs[0].startswith("Hopper-v4__authors__3__")
    events = EventAccumulator(str(tmp_path / "runs" / runs[0]))
    events.Reload()
    points = [(s.step, s.value) for s in events.Scalars("eval/rl_return")]
    # the budget of 7 frames replaced their 1e6, checked between their loop's turns (frame 8 is the last)
    assert points == [(2000 * k, 20.0 * k) for k in (1, 2, 3, 4)]
    assert [s.step for s in events.Scalars("charts/SPS")] == [2000, 4000, 6000, 8000]


def test_frames_per_second_beside_their_test_returns_count_from_the_start():
    class Writer:
        def __init__(self):
            self.scalars = []

        def add_scalar(self, tag, value, step):
            self.scalars.append((tag, value, step))

        def flush(self):
            pass

    now = [100.0]
    handler = authors_compat.TestReturnToTensorBoard(Writer(), clock=lambda: now[0])
    now[0] = 150.0  # 4,000 frames (two test lines) in 50 s: 80 frames/s
    handler.emit(logging.makeLogRecord({"msg": "evaluate_num \t2, the ep_r is \t31.5, env is \tHopper-v4"}))
    assert handler.writer.scalars == [("eval/rl_return", 31.5, 4000), ("charts/SPS", 80, 4000)]


def test_numpy_2_is_refused_in_one_line(stand_in_checkout, capsys):
    with pytest.raises(SystemExit):
        authors_compat.main(["--authors-dir", str(stand_in_checkout), "--total-timesteps", "7"])
    assert "needs numpy<2" in capsys.readouterr().err


def test_run_py_variant_authors_needs_its_venv_and_checkout(tmp_path, capsys):
    with pytest.raises(SystemExit):
        run.main(
            [
                "--variants",
                "authors",
                "--authors-python",
                sys.executable,
                "--authors-dir",
                str(tmp_path),
                "--out",
                str(tmp_path),
            ]
        )
    assert "needs --authors-python and an --authors-dir that holds run_re2.py" in capsys.readouterr().err


def test_run_py_runs_the_authors_job_through_the_compat_layer(stand_in_checkout, tmp_path):
    cmd = run.authors_command(sys.executable, str(stand_in_checkout), "Hopper-v4", 2, 50000, ["-pop_size=5"])
    assert cmd[1] == os.path.join(ROOT, "benchmark", "authors_compat.py")
    assert cmd[-4:] == ["--", "-env=Hopper-v4", "-seed=2", "-pop_size=5"]
    stale = tmp_path / "grid" / "Hopper-v4" / "authors" / "seed2" / "runs" / "Hopper-v4__authors__2__1"
    stale.mkdir(parents=True)
    (stale / "events.out.tfevents.1").write_text("a partial run of an interrupted job")
    rc = run.main(
        [
            "--env-ids",
            "Hopper-v4",
            "--seeds",
            "2",
            "--variants",
            "authors",
            "--total-timesteps",
            "7",
            "--authors-python",
            sys.executable,
            "--authors-dir",
            str(stand_in_checkout),
            "--out",
            str(tmp_path / "grid"),
        ]
    )
    log = open(tmp_path / "grid" / "Hopper-v4" / "authors" / "seed2" / "log.txt").read()
    assert not stale.exists()  # no checkpoint to resume from: the restarted job never sits beside a partial run
    if authors_compat.numpy_major() >= 2:  # this venv: the job fails with the one line, and is not marked done
        assert rc == 1 and "needs numpy<2" in log
        assert not (tmp_path / "grid" / "Hopper-v4" / "authors" / "seed2" / "done.json").exists()
    else:
        assert rc == 0 and "finished Hopper-v4__authors__2__" in log
