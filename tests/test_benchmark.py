"""benchmark/run.py (local pool, local Ray when installed), benchmark/report.py on event files written here, and
benchmark/count_flops.py."""

import dataclasses
import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, table_cells

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import report  # noqa: E402
import run  # noqa: E402
import speed  # noqa: E402

TINY = (
    "--learning-starts 100 --critic-hidden 16 --critic-layers 1 --actor-hidden 16 --pop-size 2 --batch-size 16 "
    "--eval-freq 100 --eval-episodes 1 --bias-eval-freq 0 --print-freq 0 --buffer-size 1000"
)


def grid(out, *more):
    return run.main(
        [
            "--env-ids",
            "Hopper-v4",
            "--seeds",
            "1",
            "--variants",
            "erltd",
            "sac",
            "--total-timesteps",
            "300",
            "--extra",
            TINY,
            "--out",
            str(out),
            "--workers",
            "2",
            "--progress-every",
            "1",
            *more,
        ]
    )


def test_local_pool_runs_a_two_job_grid_and_resumes_without_rerunning(tmp_path, capsys):
    assert grid(tmp_path) == 0
    for variant in ("erltd", "sac"):
        summary = json.load(open(tmp_path / "Hopper-v4" / variant / "seed1" / "done.json"))
        assert summary["frames"] == 300
    assert json.load(open(tmp_path / "Hopper-v4" / "sac" / "seed1" / "done.json"))["population_frames"] == 0
    assert "done 2/2" in capsys.readouterr().out
    assert grid(tmp_path) == 0  # the same command again: nothing to do
    assert "0 jobs to run, 2 already done" in capsys.readouterr().out


def test_a_failed_job_is_reported_with_its_log_and_the_others_finish(tmp_path, capsys):
    rc = run.main(
        [
            "--env-ids",
            "Hopper-v4",
            "--seeds",
            "1",
            "--variants",
            "erltd",
            "broken=--num-q 1",
            "--total-timesteps",
            "300",
            "--extra",
            TINY,
            "--out",
            str(tmp_path),
            "--workers",
            "2",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 1
    assert f"FAILED (exit 1): {tmp_path / 'Hopper-v4' / 'broken' / 'seed1' / 'log.txt'}" in out
    assert "needs an ensemble" in open(tmp_path / "Hopper-v4" / "broken" / "seed1" / "log.txt").read()
    assert (tmp_path / "Hopper-v4" / "erltd" / "seed1" / "done.json").is_file()
    assert not (tmp_path / "Hopper-v4" / "broken" / "seed1" / "done.json").exists()


def test_unknown_variant_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit):
        run.main(["--variants", "nope", "--out", str(tmp_path)])


@pytest.fixture
def untracked_folder():
    """A large untracked folder in the checkout (as a virtual environment not named .venv would be)."""
    folder = os.path.join(ROOT, "untracked-env-for-test")
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "big.bin"), "wb") as f:
        f.truncate(300 * 2**20)  # 300 MiB, sparse: Ray refuses a working_dir package over its limit
    yield folder
    import shutil

    shutil.rmtree(folder, ignore_errors=True)


def test_ray_ships_the_tracked_files_only(untracked_folder):
    files = run.repository_files()
    assert "erltd_continuous.py" in files and "benchmark/run.py" in files and "requirements.txt" in files
    assert not any(f.startswith("untracked-env-for-test") or f.startswith("benchmark/results/") for f in files)
    tree = run.shipped_tree()
    try:
        shipped = {os.path.relpath(os.path.join(d, n), tree) for d, _, ns in os.walk(tree) for n in ns}
        assert shipped == set(files)
    finally:
        import shutil

        shutil.rmtree(tree)


def test_a_ray_rerun_whose_jobs_are_all_done_starts_no_ray(tmp_path, monkeypatch, capsys):
    done = tmp_path / "Hopper-v4" / "erltd" / "seed1"
    done.mkdir(parents=True)
    (done / "done.json").write_text("{}")
    monkeypatch.setitem(sys.modules, "ray", None)  # importing it would fail
    assert run.main(["--env-ids", "Hopper-v4", "--seeds", "1", "--variants", "erltd", "--out", str(tmp_path), "--ray"]) == 0
    assert "0 jobs to run, 1 already done" in capsys.readouterr().out


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is optional (benchmark/requirements.txt)")
def test_local_ray_runs_the_same_grid(tmp_path, untracked_folder):
    # in a subprocess with a time limit, so that a Ray that cannot start fails the test instead of hanging it
    cmd = [
        sys.executable,
        os.path.join(ROOT, "benchmark", "run.py"),
        "--env-ids",
        "Hopper-v4",
        "--seeds",
        "1",
        "--variants",
        "erltd",
        "sac",
        "--total-timesteps",
        "300",
        "--extra",
        TINY,
        "--out",
        str(tmp_path),
        "--ray",
        "--progress-every",
        "5",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=480)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "done 2/2" in result.stdout
    for variant in ("erltd", "sac"):
        seed_dir = tmp_path / "Hopper-v4" / variant / "seed1"
        assert json.load(open(seed_dir / "done.json"))["frames"] == 300
        assert any(name.startswith("events.out") for _, _, names in os.walk(seed_dir) for name in names)


# ---------------------------------------------------------------- report.py
def write_run(root, env, variant, seed, points, sps=100.0):
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(os.path.join(root, f"{env}__{variant}__{seed}__123"))
    for step, value in points:
        writer.add_scalar("eval/return", value, step)
    writer.add_scalar("charts/SPS", sps, points[-1][0] if points else 0)
    writer.close()


def test_report_draws_another_grids_runs_beside_under_their_own_label(tmp_path):
    """--beside: mujoco-100k's erltd seed 1 next to mujoco-300k's erltd seed 1, not merged into one variant."""
    write_run(tmp_path / "long", "Hopper-v4", "erltd", 1, [(0, 0.0), (1000, 10.0), (3000, 30.0)])
    write_run(tmp_path / "short", "Hopper-v4", "erltd", 1, [(0, 0.0), (1000, 4.0)])
    flags = ["--frames", "1000", "--beside", str(tmp_path / "short"), "@100k", "--reference", "erltd"]
    assert report.main([str(tmp_path / "long"), *flags, "--out", str(tmp_path / "out"), "--reps", "20"]) == 0
    table = open(tmp_path / "out" / "table.md").read()
    assert "| Hopper-v4 | erltd | 1 | 10.0 ± 0.0 (n=1) |" in table
    assert "| Hopper-v4 | erltd @100k | 1 | 4.0 ± 0.0 (n=1) |" in table


def test_report_tables_curves_and_skips(tmp_path, capsys):
    runs = tmp_path / "runs"
    # variant A: return = frames / 100 + seed; variant B: constant 7 and 9; B's seed 3 stops early
    for seed in (1, 2):
        write_run(runs, "Hopper-v4", "A", seed, [(s, s / 100 + seed) for s in (0, 1000, 2000, 3000)], sps=50 * seed)
        write_run(runs, "Hopper-v4", "B", seed, [(s, 5.0 + 2 * seed) for s in (0, 1000, 2000, 3000)])
    write_run(runs, "Hopper-v4", "B", 3, [(0, 0.0), (1000, 0.0)])
    write_run(runs, "Walker2d-v4", "A", 1, [(0, 1.0), (1500, 3.0), (3000, 5.0)])
    write_run(runs, "Walker2d-v4", "A", 2, [(0, 1.0)])  # one point only
    os.makedirs(runs / "not_a_run")
    os.makedirs(runs / "Hopper-v4__D__1__5")  # a run that died before writing events
    os.makedirs(runs / "job"), open(runs / "job" / "log.txt", "w").close()
    from torch.utils.tensorboard import SummaryWriter

    w = SummaryWriter(str(runs / "Hopper-v4__C__1__9"))  # events, but no eval/return
    w.add_scalar("charts/SPS", 1.0, 0)
    w.close()

    assert report.main([str(runs), "--frames", "1000", "2500", "--out", str(tmp_path / "out")]) == 0
    table = open(tmp_path / "out" / "table.md").read()
    # A at 1000 frames: seeds give 11 and 12 -> 11.5 ± 0.5; at 2500 (interpolated): 26 and 27 -> 26.5 ± 0.5
    assert "| Hopper-v4 | A | 2 | 11.5 ± 0.5 (n=2) | 26.5 ± 0.5 (n=2) |" in table
    # B at 1000: 7, 9 and 0 -> mean 5.333, std 3.859; at 2500 only the two long seeds: 8.0 ± 1.0
    assert "| Hopper-v4 | B | 3 | 5.3 ± 3.9 (n=3) | 8.0 ± 1.0 (n=2) |" in table
    assert "| Walker2d-v4 | A | 1 | 2.3 ± 0.0 (n=1) | 4.3 ± 0.0 (n=1) |" in table
    assert "| Hopper-v4 | A | 75.0 ± 25.0 |" in table  # frames/s: 50 and 100
    out = capsys.readouterr().out
    assert "Hopper-v4__B__3__123: too short for 2500 frames (last eval/return at 1000)" in out
    assert "Walker2d-v4__A__2__123: too short: 1 eval/return point(s)" in out
    assert "Hopper-v4__C__1__9: no eval/return scalars" in out
    assert "Hopper-v4__D__1__5: no event file" in out and "job: no event file (see its log.txt)" in out
    assert "not_a_run" not in out
    png = open(tmp_path / "out" / "curves.png", "rb").read()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def write_provenance(folder, **fields):
    record = {
        "commit": "c1",
        "script": "erltd_drq_pixels.py",
        "script_sha256": "a" * 64,
        "packages_sha256": "p" * 64,
        "resumed_at_frame": None,
        **fields,
    }
    with open(os.path.join(folder, "provenance.json"), "w") as f:
        json.dump([record], f)


def test_report_warns_once_per_kind_when_a_tables_runs_mix_provenance(tmp_path, capsys):
    runs = tmp_path / "runs"
    for seed in (1, 2, 3):
        write_run(runs, "cartpole-swingup", "sac", seed, [(0, 1.0), (1000, 2.0)])
        write_run(runs, "cartpole-swingup", "erltd", seed, [(0, 1.0), (1000, 2.0)])
    for seed in (1, 2, 3):  # the same script digest and packages everywhere, though a results commit between
        write_provenance(runs / f"cartpole-swingup__sac__{seed}__123", commit=f"c{seed}")
    assert report.main([str(runs), "--frames", "1000", "--reps", "10"]) == 0
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("mixed provenance")]
    assert lines == [
        "mixed provenance: no provenance.json for cartpole-swingup erltd seed 1, cartpole-swingup erltd "
        "seed 2, cartpole-swingup erltd seed 3"
    ]  # and none for the commits: the script is the same
    for seed in (1, 2, 3):
        write_provenance(
            runs / f"cartpole-swingup__erltd__{seed}__123",
            **({"script_sha256": "b" * 64, "packages_sha256": "q" * 64} if seed == 3 else {}),
        )
    # a reference job: its record two levels up (<job>/runs/<run>), its code's commit and changes as the algorithm
    job = tmp_path / "job"
    write_run(job / "runs", "cartpole-swingup", "drq-authors", 1, [(0, 1.0), (1000, 2.0)])
    write_run(tmp_path / "job2" / "runs", "cartpole-swingup", "drq-authors", 2, [(0, 1.0), (1000, 2.0)])
    write_run(tmp_path / "job3" / "runs", "cartpole-swingup", "drq-authors", 3, [(0, 1.0), (1000, 2.0)])
    # job3: the same commit from a checkout at another path, one code with job
    for folder, diff, path in (
        (job, None, "/src/drq"),
        (tmp_path / "job2", "d" * 64, "/src/drq"),
        (tmp_path / "job3", None, "/x/drq"),
    ):
        write_provenance(folder, script=None, script_sha256=None, code_dir=path, code_commit="dd040f1", code_diff_sha256=diff)
    assert report.main([str(tmp_path), "--frames", "1000", "--reps", "10"]) == 0
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("mixed provenance")]
    assert lines == [
        "mixed provenance: drq-authors (their code) runs mix versions of the algorithm: dd040f1: cartpole-swingup "
        "drq-authors seed 1, cartpole-swingup drq-authors seed 3; dd040f1+dddddddd: cartpole-swingup drq-authors seed 2",
        "mixed provenance: erltd_drq_pixels.py runs mix versions of the algorithm: aaaaaaaaaaaa: cartpole-swingup "
        "erltd seed 1, cartpole-swingup erltd seed 2, cartpole-swingup sac seed 1, cartpole-swingup sac seed 2, "
        "cartpole-swingup sac seed 3; bbbbbbbbbbbb: cartpole-swingup erltd seed 3",
        "mixed provenance: erltd_drq_pixels.py runs mix installed packages (pip freeze): pppppppppppp: "
        "cartpole-swingup erltd seed 1, cartpole-swingup erltd seed 2, cartpole-swingup sac seed 1, cartpole-swingup "
        "sac seed 2, cartpole-swingup sac seed 3; qqqqqqqqqqqq: cartpole-swingup erltd seed 3",
    ]
    assert "\n".join(lines) in (tmp_path / "table.md").read_text()


def test_report_names_the_runs_of_one_variant_that_ran_on_other_processors(tmp_path, capsys):
    runs = tmp_path / "runs"
    for seed, cpu in ((1, "Intel(R) Xeon(R) Processor"), (2, "AMD EPYC"), (3, "Intel(R) Xeon(R) Processor")):
        write_run(runs, "cartpole-swingup", "sac", seed, [(0, 1.0), (1000, 2.0)])
        write_provenance(runs / f"cartpole-swingup__sac__{seed}__123", cpu=cpu)
    assert report.main([str(runs), "--frames", "1000", "--reps", "10"]) == 0
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("mixed provenance")]
    assert lines == [
        "mixed provenance: erltd_drq_pixels.py runs mix processors (CPU or GPU model: frames/s are not "
        "comparable, numbers may differ in rounding): AMD EPYC: cartpole-swingup sac seed 2; Intel(R) "
        "Xeon(R) Processor: cartpole-swingup sac seed 1, cartpole-swingup sac seed 3"
    ]


def test_published_references_are_drawn_and_tabulated_inside_their_frames_only(tmp_path, capsys):
    runs = tmp_path / "runs"
    for seed in (1, 2):
        write_run(runs, "cartpole-swingup", "sac", seed, [(0, 10.0), (1000, 20.0 * seed), (2000, 30.0)])
    write_run(runs, "Hopper-v4", "sac", 1, [(0, 1.0), (2000, 2.0)])
    published = tmp_path / "published.csv"
    published.write_text(
        "env,label,frames,mean,std,seeds,source\n"
        "cartpole-swingup,DrQ data,0,0,2,10,their data csv\n"
        "cartpole-swingup,DrQ data,1600,160,18,10,their data csv\n"
        "cartpole-swingup,paper,2000,789,13,10,paper Table 1\n"
    )
    assert report.main([str(runs), "--frames", "800", "2000", "--published", str(published), "--reps", "10"]) == 0
    table = open(runs / "table.md").read()
    assert "| cartpole-swingup | DrQ data | 10 | 80.0 ± 10.0 | — |" in table  # halfway; past its last frame: none
    assert "| cartpole-swingup | paper | 10 | — | 789.0 ± 13.0 |" in table
    assert "- DrQ data: their data csv" in table and "- paper: paper Table 1" in table
    assert "| cartpole-swingup | sac | 2 |" in table  # the runs' own rows are still there
    png = open(runs / "curves.png", "rb").read()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    bad = tmp_path / "bad.csv"
    bad.write_text("env,frames\ncartpole-swingup,0\n")
    with pytest.raises(SystemExit):
        report.main([str(runs), "--published", str(bad)])
    assert "--published: KeyError" in capsys.readouterr().err


def test_drq_published_keeps_the_frames_all_their_seeds_reached_and_the_papers_entries(tmp_path):
    import drq_published

    (tmp_path / "drq" / "data").mkdir(parents=True)
    (tmp_path / "drq" / "data" / "dmc_planet_bench.csv").write_text(
        "step,episode,episode_reward,env,seed,agent\n0,0,10,cartpole_swingup,1,DrQ\n0,0,20,cartpole_swingup,2,DrQ\n"
        "16000,16,100,cartpole_swingup,1,DrQ\n16000,16,300,cartpole_swingup,2,DrQ\n"
        "32000,32,400,cartpole_swingup,1,DrQ\n"  # seed 2 never reached 32000: the point is left out
        "16000,16,999,cartpole_swingup,1,CURL\n16000,16,999,walker_walk,1,DrQ\n"
    )
    out = tmp_path / "published.csv"
    assert drq_published.main(["--drq-dir", str(tmp_path / "drq"), "--out", str(out)]) == 0
    tables = report.read_published([str(out)])
    drq = tables[("cartpole-swingup", "DrQ, their data")]
    assert drq["steps"].tolist() == [0, 16000] and drq["values"].tolist() == [15.0, 200.0]
    assert drq["std"].tolist() == [5.0, 100.0] and drq["seeds"] == 2
    paper = tables[("cartpole-swingup", "ERL-TD (DrQ), paper Table 1")]
    assert paper["steps"].tolist() == [100_000] and paper["values"].tolist() == [789.0] and paper["seeds"] == 10
    with pytest.raises(SystemExit):
        drq_published.main(["--drq-dir", str(tmp_path), "--out", str(out)])


def test_report_restores_an_evaluation_that_a_resume_purged_from_the_jobs_done_json(tmp_path):
    for seed, points in ((1, [(0, 10.0), (1000, 30.0), (2000, 50.0)]), (2, [(0, 10.0), (2000, 50.0)])):
        job = tmp_path / "cartpole-swingup" / "sac" / f"seed{seed}"
        write_run(job / "runs", "cartpole-swingup", "sac", seed, points)
        history = [{"frames": 0, "return": 10.0}, {"frames": 1000, "return": 20.0 * seed}, {"frames": 2000, "return": 50.0}]
        (job / "done.json").write_text(json.dumps({"eval_history": history}))
    assert report.main([str(tmp_path), "--frames", "1000", "--reps", "10", "--learning-from", "0"]) == 0
    table = open(tmp_path / "table.md").read()
    assert "| cartpole-swingup | sac | 2 | 35.0 ± 5.0 (n=2) |" in table  # seed 2's 40 from done.json, not 30
    assert "seed2/runs/cartpole-swingup__sac__2__123: eval/return at frame(s) 1,000 from its job's done.json" in table
    assert "seed1/runs" not in table.split("Restored evaluations:")[1]


def test_report_without_runs_fails_clearly(tmp_path, capsys):
    assert report.main([str(tmp_path)]) == 1
    assert "no usable runs" in capsys.readouterr().err


def test_interpolation_matches_numpy():
    run_ = {"steps": np.array([0.0, 10.0, 20.0]), "values": np.array([0.0, 5.0, 30.0])}
    assert report.value_at(run_, 15) == pytest.approx(17.5)
    assert report.value_at(run_, 25) is None


def test_a_job_with_a_checkpoint_but_no_done_json_resumes_from_it(tmp_path, capsys):
    assert grid(tmp_path, "--variants", "erltd", "--extra", TINY + " --checkpoint-freq 150") == 0
    job = tmp_path / "Hopper-v4" / "erltd" / "seed1"
    first = json.load(open(job / "done.json"))
    os.remove(job / "done.json")  # as if the job had been killed after its last checkpoint
    assert grid(tmp_path, "--variants", "erltd", "--extra", TINY + " --checkpoint-freq 150") == 0
    log = open(job / "log.txt").read()
    assert "resuming from runs/" in log and "resumed Hopper-v4__erltd__1__" in log
    assert log.count("summary ") == 2  # the first attempt's log is kept
    again = json.load(open(job / "done.json"))
    assert again["run_name"] == first["run_name"] and again["frames"] == 300


def test_a_job_without_a_checkpoint_restarts_clean_never_beside_its_partial_run(tmp_path, capsys):
    assert grid(tmp_path, "--variants", "erltd", "--extra", TINY + " --checkpoint-freq 0") == 0
    job = tmp_path / "Hopper-v4" / "erltd" / "seed1"
    first = json.load(open(job / "done.json"))["run_name"]
    os.remove(job / "done.json")  # as if the job had been stopped before its first checkpoint
    assert grid(tmp_path, "--variants", "erltd", "--extra", TINY + " --checkpoint-freq 0") == 0
    runs = os.listdir(job / "runs")
    assert len(runs) == 1 and runs[0] != first  # report.py would otherwise read two runs of one seed
    assert f"no checkpoint to resume from: removed runs/{first}; starting again" in open(job / "log.txt").read()


def test_a_summary_with_nan_is_not_a_success():
    assert run.strict_summary('{"final_return": NaN}') is None
    assert run.strict_summary('{"final_return": null}') == {"final_return": None}


def test_report_window_averages_each_seeds_points_up_to_each_column(tmp_path):
    runs = tmp_path / "runs"
    # training-episode-like points: seed 1 ends its last episode at 2900, before the 3000 column
    write_run(runs, "Hopper-v4", "A", 1, [(500, 1.0), (900, 3.0), (1500, 10.0), (2100, 20.0), (2900, 30.0)])
    write_run(runs, "Hopper-v4", "A", 2, [(400, 5.0), (1000, 7.0), (2600, 40.0), (3000, 50.0)])
    assert report.main([str(runs), "--frames", "1000", "3000", "--window", "1000", "--out", str(tmp_path / "out")]) == 0
    table = open(tmp_path / "out" / "table.md").read()
    # 1000: seed 1 mean(1, 3) = 2, seed 2 mean(5, 7) = 6 -> 4 ± 2; 3000: (2000, 3000] holds seed 1's 20 and 30
    # -> 25 and seed 2's 40 and 50 -> 45, so 35 ± 10 (seed 1 counts, though its last point is before 3000)
    assert "| Hopper-v4 | A | 2 | 4.0 ± 2.0 (n=2) | 35.0 ± 10.0 (n=2) |" in table


def test_report_learning_phase_rate_from_the_points_event_times(tmp_path):
    """--learning-from F: frames/s from each seed's first point at or past F to its last, by the events' wall times
    (the authors' code and ours log their evaluations at different frames; the random phase is left out)."""
    from torch.utils.tensorboard import SummaryWriter

    for seed, (walls, rate) in enumerate([((0, 10, 110, 210), 10.0), ((0, 10, 60, 110), 20.0)], start=1):
        writer = SummaryWriter(str(tmp_path / "runs" / f"Hopper-v4__A__{seed}__123"))
        for step, wall in zip((0, 1000, 2000, 3000), walls):  # 1000 random frames in 10 s, then `rate` frames/s
            writer.add_scalar("eval/return", 1.0, step, walltime=1000.0 + wall)
        writer.add_scalar("charts/SPS", 1.0, 3000)
        writer.close()
    assert (
        report.main([str(tmp_path / "runs"), "--frames", "2000", "--learning-from", "1000", "--out", str(tmp_path / "out")])
        == 0
    )
    assert "| Hopper-v4 | A | 1.0 ± 0.0 | 15.0 ± 5.0 |" in open(tmp_path / "out" / "table.md").read()


def test_report_per_seed_table_reads_each_seed(tmp_path):
    """--per-seed: a row per seed with its own interpolated values and frames/s (the whole run's charts/SPS and, with
    --learning-from, its own learning-phase rate), seeds in order, below the mean +/- std tables."""
    from torch.utils.tensorboard import SummaryWriter

    for seed, (values, walls, sps) in {
        2: ((0, 10, 30, 50), (0, 10, 60, 110), 7.0),
        1: ((0, 20, 40, 60), (0, 10, 110, 210), 3.0),
    }.items():
        writer = SummaryWriter(str(tmp_path / "runs" / f"Hopper-v4__A__{seed}__123"))
        for step, value, wall in zip((0, 1000, 2000, 3000), values, walls):
            writer.add_scalar("eval/return", value, step, walltime=1000.0 + wall)
        writer.add_scalar("charts/SPS", sps, 3000)
        writer.close()
    assert (
        report.main(
            [
                str(tmp_path / "runs"),
                "--frames",
                "1500",
                "3000",
                "--learning-from",
                "1000",
                "--per-seed",
                "--out",
                str(tmp_path / "out"),
            ]
        )
        == 0
    )
    table = open(tmp_path / "out" / "table.md").read()
    rows = [line for line in table.splitlines() if line.startswith("| Hopper-v4 | A | ")]
    assert rows[-2:] == [
        "| Hopper-v4 | A | 1 | 30.0 | 60.0 | 3.0 | 10.0 |",  # (20 + 40) / 2 at 1500; 2000 / 200 s
        "| Hopper-v4 | A | 2 | 20.0 | 50.0 | 7.0 | 20.0 |",
    ]  # 2000 frames in 100 s
    assert table.index("Each seed's `eval/return`") > table.index("frames/s (mean")


def score_rows(table_text):
    """The rows of a report.py table.md's score tables: the means and, with --per-seed, each seed's row (the readings
    cite both); not the frames/s summary."""
    rows, in_speed_table = [], False
    for line in table_text.splitlines():
        if line.startswith("| env"):
            in_speed_table = "frames/s (mean" in line
        elif line.startswith("| ") and not in_speed_table:
            rows.append(line)
    return rows


def tracked_files(folder, copy):
    """A copy of the files of `folder` that git tracks (a grid still running beside them made no committed table), or
    `folder` itself outside a git checkout."""
    import shutil

    try:
        names = subprocess.run(
            ["git", "-C", folder, "ls-files", "-z", "."], capture_output=True, text=True, check=True
        ).stdout.split("\0")
    except (OSError, subprocess.CalledProcessError):
        return folder
    for name in filter(None, names):
        os.makedirs(os.path.dirname(os.path.join(copy, name)), exist_ok=True)
        shutil.copy2(os.path.join(folder, name), os.path.join(copy, name))
    return str(copy) if any(names) else folder


@pytest.mark.parametrize(
    "folder, table, flags",
    [
        ("cartpole-pixels-20k", "table.md", "--frames 10000 15000 20000"),
        ("hopper-30k", "table.md", "--frames 10000 20000 30000"),
        ("halfcheetah-lag-50k", "table.md", "--frames 10000 20000 30000 50000"),
        *[
            ("sac-parity-50k", f"{sub}table.md", f"--frames 10000 20000 30000 50000 --reference sac-cleanrl --reps 20 {flags}")
            for sub, flags in (
                ("", "--tag charts/episodic_return --window 5000"),
                ("eval_return/", "--tag eval/return"),
                ("alpha/", "--tag losses/alpha --window 1000 --digits 3"),
            )
        ],
        (
            "authors-50k",
            "table.md",
            "--frames 10000 20000 30000 40000 50000 --tag eval/rl_return --learning-from 10000 --reference authors --per-seed",
        ),
        (
            "sac-settings-50k",
            "table.md",  # beside sac-parity-50k's three sac-cleanrl seeds, the variants' common start
            "results/sac-parity-50k/HalfCheetah-v4/sac-cleanrl --frames 10000 20000 30000 50000 --per-seed --reference "
            "sac-cleanrl --reps 20",
        ),
        ("mujoco-100k", "table.md", "--frames 25000 50000 100000 --reps 20"),  # reps: aggregate.md is not compared
        ("mujoco-100k", "last-20k/rl_return/table.md", "--frames 50000 100000 --window 20000 --tag eval/rl_return --reps 20"),
        # mujoco-300k grows job by job: each landing job is committed with these tables regenerated (issue 40)
        ("mujoco-300k", "table.md", "--frames 50000 100000 200000 300000 --reference sac-cleanrl --per-seed --reps 20"),
        (
            "mujoco-300k",
            "rl_return/table.md",
            "--frames 50000 100000 200000 300000 --reference sac-cleanrl --per-seed --tag eval/rl_return --reps 20",
        ),
        (
            "mujoco-300k",
            "last-50k/table.md",
            "--frames 100000 200000 300000 --window 50000 --reference sac-cleanrl --per-seed --reps 20",
        ),
        (
            "mujoco-300k",
            "elite_beats_rl/table.md",
            "--tag eval/elite_beats_rl --frames 100000 200000 300000 --window 100000 --per-seed --digits 2 "
            "--reference sac-cleanrl --reps 20",
        ),
        (
            "mujoco-300k",
            "every-10k/table.md",
            "--frames "
            + " ".join(str(frame) for frame in range(10000, 300001, 10000))
            + " --reference sac-cleanrl --per-seed --reps 20",
        ),
        (
            "mujoco-300k",
            "beside-100k/table.md",
            "--beside results/mujoco-100k/HalfCheetah-v4/erltd @100k --beside results/mujoco-100k/Ant-v4/erltd @100k "
            "--frames 50000 100000 --reference sac-cleanrl --per-seed --reps 20",
        ),
        (
            "pixels-100k",
            "table.md",
            "--frames 20000 40000 60000 80000 100000 --reference drq-authors --published "
            "results/pixels-100k/published.csv --per-seed --learning-from 10000 --reps 20",
        ),
        # the tables that benchmark/results/CLAIMS.md cites besides those above
        *[
            (
                f"mujoco-300k/{env}",
                f"../per-env/{env}/table.md",
                "--frames 50000 100000 200000 300000 --reference sac-cleanrl --reps 20",
            )
            for env in ("HalfCheetah-v4", "Ant-v4")
        ],
        *[
            (f"mujoco-100k/{env}", f"../paper-steps/{env}/table.md", "--frames 20000 40000 --per-seed --reps 20")
            for env in ("Hopper-v4", "HalfCheetah-v4", "Ant-v4")
        ],
        *[
            (
                f"mujoco-100k/{env}",
                f"../paper-steps/{env}/rl_return/table.md",
                "--frames 20000 40000 --per-seed --tag eval/rl_return --reps 20",
            )
            for env in ("Hopper-v4", "HalfCheetah-v4", "Ant-v4")
        ],
        ("mujoco-100k", "rl_return/table.md", "--frames 25000 50000 100000 --tag eval/rl_return --reps 20"),
        ("mujoco-100k", "last-20k/table.md", "--frames 50000 100000 --window 20000 --reps 20"),
        # the Hopper-v4 ablations (CLAIMS rows 8-10): the ablations against erltd
        *[
            (
                "mujoco-100k/Hopper-v4",
                f"../hopper-ablations/{sub}table.md",
                f"{frames} --reference erltd --reps 20{tag}",
            )
            for sub, frames in (("", "--frames 25000 50000 100000"), ("last-20k/", "--frames 50000 100000 --window 20000"))
            for tag in ("", " --tag eval/rl_return")
            for sub in [sub + ("rl_return/" if tag else "")]
        ],
        # CLAIMS rows 22-23: a level against 0 (one-sample), every bias evaluation's 10k mark
        (
            "mujoco-100k/Hopper-v4/erltd",
            "../../hopper-ablations/sigma-level/table.md",
            "--tag q/sigma_mean --frames "
            + " ".join(str(frame) for frame in range(10000, 100001, 10000))
            + " --per-seed --digits 3 --reference erltd --pair 0 erltd --reps 20",
        ),
        (
            "mujoco-100k/Hopper-v4/erltd",
            "../../hopper-ablations/bias-level/table.md",
            "results/mujoco-100k/Hopper-v4/mean --tag q/normalized_bias --frames "
            + " ".join(str(frame) for frame in range(10000, 100001, 10000))
            + " --per-seed --digits 3 --reference erltd --pair 0 mean --pair 0 erltd --reps 20",
        ),
        (
            "mujoco-100k/Hopper-v4",
            "../hopper-ablations/normalized_bias/table.md",
            "--frames 30000 50000 100000 --tag q/normalized_bias --reference erltd --per-seed --digits 3 --reps 20",
        ),
        # chain-300k (issue 50): beside mujoco-300k's HalfCheetah-v4 runs, each link a pair, each variant against erltd
        (
            "chain-300k",
            "table.md",
            "results/mujoco-300k/HalfCheetah-v4 --frames 50000 100000 200000 300000 --reference sac-cleanrl --per-seed "
            "--pair sac-cleanrl sac-cleanrl+tv-critics --pair sac-cleanrl+tv-critics erltd-cleanrl+fixed-batch "
            "--pair erltd-cleanrl+fixed-batch erltd-cleanrl --pair erltd-cleanrl erltd --pair erltd-cleanrl "
            "erltd-cleanrl+gaussian --pair erltd sac-cleanrl+tv-critics --pair erltd erltd-cleanrl+fixed-batch "
            "--pair erltd erltd-cleanrl+gaussian --reps 20",
        ),
        # chain-300k-ant (issue 50): the configurations that beat the defaults on HalfCheetah-v4, beside mujoco-300k's Ant-v4
        *[
            (
                "chain-300k-ant",
                f"{sub}table.md",
                "results/mujoco-300k/Ant-v4 --frames 50000 100000 200000 300000 --reference sac-cleanrl --per-seed "
                "--pair erltd sac-cleanrl+tv-critics --pair sac-cleanrl sac-cleanrl+tv-critics "
                f"--pair erltd erltd-cleanrl+gaussian --reps 20{more}",
            )
            for sub, more in (("", ""), ("last-50k/", " --window 50000"), ("rl_return/", " --tag eval/rl_return"))
        ],
        # hopper-300k (issue 50): erltd against sac-cleanrl on Hopper-v4 at 300k, the tables of every job landed
        *[
            (
                "hopper-300k",
                f"{sub}table.md",
                f"--frames 50000 100000 200000 300000 --reference sac-cleanrl --per-seed --reps 20{more}",
            )
            for sub, more in (("", ""), ("last-50k/", " --window 50000"), ("rl_return/", " --tag eval/rl_return"))
        ],
        # CLAIMS row 4: Humanoid-v4 at 40k against both SAC baselines, each a pair (issue 51 item 4)
        *[
            (
                "humanoid-40k",
                f"{sub}table.md",
                "--frames 10000 20000 30000 40000 --reference sac --per-seed --pair sac erltd --pair sac-cleanrl erltd "
                f"--pair sac sac-cleanrl --reps 20{tag}",
            )
            for sub, tag in (("", ""), ("rl_return/", " --tag eval/rl_return"))
        ],
        (
            "pixels-100k",
            "every-evaluation/table.md",
            "--frames 10000 20000 30000 40000 50000 60000 70000 80000 90000 "
            "100000 --reference drq-authors --published results/pixels-100k/published.csv --per-seed --learning-from 10000 "
            "--reps 20",
        ),
    ],
)
def test_report_regenerates_a_committed_table_from_what_is_committed(tmp_path, folder, table, flags):
    """The commands of benchmark/results/README.md, from what git holds: event files where they were committed, else
    each job's done.json evaluation history."""
    results = os.path.join(ROOT, "benchmark", "results", folder)
    committed = open(os.path.join(results, table)).read()
    flags = [os.path.join(ROOT, "benchmark", f) if f.startswith("results/") else f for f in flags.split()]
    assert report.main([tracked_files(results, tmp_path / "tracked"), *flags, "--out", str(tmp_path)]) == 0
    regenerated = (tmp_path / "table.md").read_text()
    assert score_rows(regenerated) == score_rows(committed) and score_rows(committed)
    # the rule's computed test beside it (issue 51): committed wherever the table has a comparison, and the same
    committed_diff = os.path.join(os.path.dirname(os.path.join(results, table)), "diff.md")
    if (tmp_path / "diff.md").exists():
        assert os.path.isfile(committed_diff), f"{committed_diff} is not committed"
        assert score_rows((tmp_path / "diff.md").read_text()) == score_rows(open(committed_diff).read())


def computed_readings(results):
    """Every comparison report.py wrote under `results`, by (mine, theirs, frames, window): the folder, the diff.md
    row's cells from the difference on, and each side's mean ± std from the table.md beside it."""
    readings = {}
    for folder, _, files in os.walk(results):
        if "diff.md" not in files or "table.md" not in files:
            continue
        window = "last-50k" if os.path.basename(folder) == "last-50k" else None
        means, columns = {}, None
        for line in open(os.path.join(folder, "table.md")):
            if line.startswith("| env"):
                header = table_cells(line)
                columns = (
                    [column.replace(" frames", "").replace(",", "") for column in header] if header[2] == "seeds" else None
                )
            elif line.startswith("| ") and columns:  # the means table, not the per-seed or frames/s ones
                row = table_cells(line)
                for column, value in zip(columns[3:], row[3:]):
                    means[(row[1], column)] = value.split(" (n=")[0]
        for line in open(os.path.join(folder, "diff.md")):
            row = table_cells(line)
            if line.startswith("| ") and not line.startswith("| env") and not line.startswith("|-"):
                _, mine, theirs, frames = row[:4]
                frames = frames.replace(",", "")
                sides = (means.get((mine, frames)), means.get((theirs, frames)))
                readings.setdefault((mine, theirs, int(frames), window), []).append((folder, sides, row[5:]))
    return readings


def test_every_reading_table_of_the_results_readme_is_what_report_py_computed():
    """Each `| reading |` table of benchmark/results/README.md (issue 50's verdicts) cites a comparison of a committed
    diff.md whole: both sides' mean ± std, the difference, its Welch interval and p, whether every seed lies beyond,
    the smallest detectable difference and the verdict; a number typed in by hand fails here."""
    results = os.path.join(ROOT, "benchmark", "results")
    readings = computed_readings(results)
    text = open(os.path.join(results, "README.md")).read().splitlines()
    checked = 0
    for number, line in enumerate(text):
        if not line.startswith("| reading |"):
            continue
        mine, theirs = (name.strip("`") for name in table_cells(line)[1:3])
        for row_number, row_line in enumerate(text[number + 2 :], start=number + 3):
            if not row_line.startswith("| "):
                break
            label, mine_cell, theirs_cell, difference, beyond, smallest, verdict = table_cells(row_line)
            window = "last-50k" if label.startswith("last 50k") else None
            candidates = [key for key in readings if key[:2] == (mine, theirs) and key[3] == window]
            frames = max(key[2] for key in candidates) if window else int(label.split()[1].rstrip("k")) * 1000
            found = []
            for folder, sides, (diff, interval, p, every, detectable, computed) in readings.get(
                (mine, theirs, frames, window), []
            ):
                cited = (sides, f"{diff} {interval}, p {p}", every, detectable)
                found.append((folder, cited, computed))
                if cited == ((mine_cell, theirs_cell), difference, beyond, smallest) and computed.split(" (")[0] == verdict:
                    break
            else:
                raise AssertionError(f"README line {row_number}'s {row_line!r} is no computed reading of {found}")
            checked += 1
    assert checked >= 34  # chain-300k's and chain-300k-ant's seven tables, hopper-300k's two


def test_updates_and_mean_batch_size_are_what_the_run_did(tmp_path, monkeypatch):
    """report.py --updates reads each run's update count and mean batch size from its logs: checked against every
    batch size a real tiny ERL-TD run passed to its SAC updates (the dynamic batch growing with a small buffer), and
    against a SAC-mode run (every update at --batch-size)."""
    import erltd_continuous as erl

    recorded = []
    update = erl.EnsembleSAC.update
    monkeypatch.setattr(erl.EnsembleSAC, "update", lambda sac, batch, **kw: (recorded.append(batch), update(sac, batch, **kw)))
    flags = dict(total_timesteps=1500, learning_starts=400, buffer_size=1500, batch_size=32, num_q=2, critic_hidden=16)
    flags.update(critic_layers=1, actor_hidden=16, distill_steps=1, distill_batch_size=8, eval_freq=500, eval_episodes=1)
    flags.update(bias_eval_freq=0, print_freq=0, checkpoint_freq=0, threads=1, cuda=False, env_id="Pendulum-v1")
    measured = {}
    for variant, more in (("erltd", dict(pop_size=3)), ("sac", dict(pop_size=0))):
        recorded.clear()
        job = tmp_path / "grid" / "Pendulum-v1" / variant / "seed1"
        summary = erl.main(erl.Args(**flags, **more, exp_name=variant, seed=1, log_dir=str(job / "runs")))
        (job / "done.json").write_text(json.dumps(summary))
        measured[variant] = (len(recorded), np.mean(recorded), len(set(recorded)))
    assert measured["erltd"][2] > 2 and measured["sac"][2] == 1  # the dynamic batch took several sizes
    groups, _ = report.collect([str(tmp_path / "grid")], "eval/return", [1000])
    for variant, (updates, mean, _) in measured.items():
        (run,) = groups[("Pendulum-v1", variant)]
        found = report.batch_sizes(run)
        assert found[0] == updates and found[1] == pytest.approx(mean, rel=1e-12), variant
    assert report.main([str(tmp_path / "grid"), "--frames", "1000", "--updates", "--out", str(tmp_path / "out")]) == 0
    assert f"| {measured['erltd'][1]:.1f} ± 0.0 |" in (tmp_path / "out" / "updates.md").read_text()


def write_events(folder, run_name, points):
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(os.path.join(folder, run_name))
    for step, value in points:
        writer.add_scalar("eval/return", value, step)
    writer.close()


def test_welch_interval_and_p_match_scipy_on_a_hand_case():
    """The rule's test: Welch's t interval and two-sided p, as scipy computes them (equal_var=False)."""
    from scipy import stats

    mine, theirs = [6243.8, 5900.1, 6588.8], [10443.3, 10143.3, 10750.0]
    difference, half_width, p = report.welch(mine, theirs)
    reference = stats.ttest_ind(mine, theirs, equal_var=False)
    low, high = reference.confidence_interval(0.95)
    assert difference == pytest.approx(np.mean(mine) - np.mean(theirs), rel=1e-12)
    assert p == pytest.approx(reference.pvalue, rel=1e-9)
    assert (difference - half_width, difference + half_width) == (pytest.approx(low, rel=1e-9), pytest.approx(high, rel=1e-9))
    # by hand: sample variances, Welch-Satterthwaite df
    va, vb = np.var(mine, ddof=1) / 3, np.var(theirs, ddof=1) / 3
    df = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 2)
    assert half_width == pytest.approx(stats.t.ppf(0.975, df) * np.sqrt(va + vb), rel=1e-12)
    # against a level (a bias against 0): the one-sample t test
    bias = [0.227, 0.573, 0.719]
    difference, half_width, p = report.welch(bias, 0.0)
    reference = stats.ttest_1samp(bias, 0.0)
    assert p == pytest.approx(reference.pvalue, rel=1e-9)
    assert difference - half_width == pytest.approx(reference.confidence_interval(0.95).low, rel=1e-9)
    assert report.separation(bias, 0.0) == "above" and report.verdict(bias, 0.0).startswith("the seeds cannot tell")


def test_verdict_follows_the_rule_and_changes_when_one_seed_crosses():
    theirs = [100.0, 110.0, 120.0]
    assert report.verdict([200.0, 210.0, 220.0], theirs) == "ahead"
    assert report.verdict([0.0, 10.0, 20.0], theirs) == "behind"
    # one seed crosses below the best of theirs: no longer every seed beyond, so no verdict either way
    crossed = report.verdict([115.0, 210.0, 220.0], theirs)
    assert crossed.startswith("the seeds cannot tell")
    # every seed beyond, but with this spread Welch's p is above 0.05: the clauses disagree, no claim
    wide = [121.0, 400.0, 900.0]
    assert report.separation(wide, theirs) == "above" and report.welch(wide, theirs)[2] > 0.05
    assert report.verdict(wide, theirs) == "the seeds cannot tell (every seed above, but p >= 0.05)"
    # Welch's p below 0.05, but one seed of theirs beyond the lowest of mine: the clauses disagree, no claim
    tight, one_far = [10.0 + 0.1 * i for i in range(10)], [0.1 * i for i in range(9)] + [10.05]
    assert report.welch(tight, one_far)[2] < 0.05 and report.separation(tight, one_far) == "no"
    assert report.verdict(tight, one_far) == "the seeds cannot tell (p < 0.05, but the seeds overlap)"
    # two seeds never give a verdict, however far apart
    assert report.verdict([900.0, 910.0], theirs).startswith("no verdict")
    assert report.verdict([100.0, 110.0, 120.0], [100.0, 110.0, 120.0]) == "the seeds cannot tell"


def test_diff_table_writes_each_comparison_and_pairs(tmp_path):
    """diff.md: every variant against --reference by default; with --pair only the pairs, in their order."""
    finals = {"sac": [100.0, 110.0, 120.0], "erltd": [200.0, 210.0, 220.0], "tv": [105.0, 115.0, 125.0]}
    for variant, values in finals.items():
        for seed, value in enumerate(values, start=1):
            write_events(str(tmp_path / "runs"), f"EnvA-v0__{variant}__{seed}__1", [(0, 0.0), (1000, value)])
    assert report.main([str(tmp_path / "runs"), "--frames", "1000", "--reference", "sac", "--reps", "20"]) == 0
    rows = [line for line in (tmp_path / "runs" / "diff.md").read_text().splitlines() if line.startswith("| EnvA")]
    assert [row.split(" | ")[1:3] for row in rows] == [["erltd", "sac"], ["tv", "sac"]]
    assert rows[0].endswith("| ahead |") and "+100.0" in rows[0]
    out = tmp_path / "chain"
    flags = ["--frames", "1000", "--reference", "sac", "--reps", "20", "--out", str(out)]
    assert report.main([str(tmp_path / "runs"), *flags, "--pair", "sac", "tv", "--pair", "tv", "erltd"]) == 0
    rows = [line for line in (out / "diff.md").read_text().splitlines() if line.startswith("| EnvA")]
    assert [row.split(" | ")[1:3] for row in rows] == [["tv", "sac"], ["erltd", "tv"]]
    assert rows[0].endswith("| the seeds cannot tell |") and rows[1].endswith("| ahead |")


def test_aggregate_statistics_on_known_values(tmp_path):
    """IQM: the mean of the middle half of the runs; P(improvement): the share of run pairs one variant wins."""
    pytest.importorskip("rliable")
    finals = {"erltd": [1.0, 2.0, 3.0, 100.0], "sac": [0.5, 0.5, 0.5, 0.5]}  # per seed, at frame 1000
    for env in ("EnvA-v0", "EnvB-v0"):
        for variant, values in finals.items():
            for seed, value in enumerate(values):
                write_events(str(tmp_path), f"{env}__{variant}__{seed}__0", [(0, 0.0), (1000, value)])
    assert report.main([str(tmp_path), "--frames", "1000", "--reps", "200"]) == 0
    text = (tmp_path / "aggregate.md").read_text()
    assert "| EnvA-v0 | erltd | 2.5 [" in text and "| EnvB-v0 | sac | 0.5 [" in text  # IQM of 1, 2, 3, 100
    # normalised by sac's mean 0.5: erltd's scores 2, 4, 6, 200 in both envs -> IQM 5; sac's own is 1
    assert "| erltd | 2 | 1,000 | 5.000 [" in text and "| sac | 2 | 1,000 | 1.000 [" in text
    assert "| erltd | 2 | 1,000 | 5.000 [" in text and "| 1.00 [1.00, 1.00] |" in text  # erltd always wins
    assert (tmp_path / "aggregate.png").stat().st_size > 1000


def test_aggregate_over_envs_counts_only_the_envs_a_variant_was_run_on(tmp_path):
    """An ablation run on one env of two is aggregated over that env alone, and says so (table and plot label)."""
    pytest.importorskip("rliable")
    for env, variant, value in [
        ("EnvA-v0", "sac", 1.0),
        ("EnvB-v0", "sac", 1.0),
        ("EnvA-v0", "erltd", 2.0),
        ("EnvB-v0", "erltd", 2.0),
        ("EnvA-v0", "mean", 3.0),
    ]:
        for seed in range(3):
            write_events(str(tmp_path), f"{env}__{variant}__{seed}__0", [(0, 0.0), (1000, value)])
    groups, _ = report.collect([str(tmp_path)], "eval/return", [1000])
    lines, aggregates = report.aggregate_tables(groups, [1000], "eval/return", "sac", reps=50)
    text = "\n".join(lines)
    assert "| mean | 1 | 1,000 | 3.000 [" in text and "| erltd | 2 | 1,000 | 2.000 [" in text
    assert aggregates[1000]["mean"][3] == 1 and aggregates[1000]["erltd"][3] == 2


def test_count_flops_counts_a_scripts_matrix_products_forward_and_backward(tmp_path):
    script = tmp_path / "two_products.py"
    script.write_text(
        "import sys, torch\n"
        "x = torch.randn(8, 16, requires_grad=True)\n"
        "w = torch.randn(16, 4)\n"
        "(x @ w).sum().backward()  # forward 2*8*16*4, backward to x only: the same again\n"
        "torch.bmm(torch.randn(3, 5, 6), torch.randn(3, 6, 7))  # 2*3*5*6*7\n"
        "print('args', sys.argv[1:])\n"
    )
    out = subprocess.run(
        [sys.executable, os.path.join(ROOT, "benchmark", "count_flops.py"), str(script), "--x", "1"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "args ['--x', '1']" in out
    counts = speed.counts_of(out)
    assert counts["flops"] == 2 * (2 * 8 * 16 * 4) + 2 * 3 * 5 * 6 * 7 and counts["ops"] >= 6


@pytest.mark.parametrize("flags", [["--against", "."], ["--with-compile", "--against", "no/such/checkout"]])
def test_speed_against_needs_compile_and_a_checkout(flags):
    """--against DIR times (d) of another checkout: without --with-compile, or where DIR holds no script, one line."""
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "benchmark", "speed.py"), *flags], capture_output=True, text=True
    )
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.strip().endswith(
        "error: --against DIR goes with --with-compile, and DIR must be a checkout holding erltd_continuous.py"
    )


def test_speed_against_pairs_the_two_checkouts_round_by_round(tmp_path, monkeypatch):
    """--with-compile --against DIR --only d d0: only that pair runs, DIR's script for (d0), and the table gives
    their ratio per round and its median (run_ours stands in for the timed runs)."""
    other = tmp_path / "old"
    other.mkdir()
    (other / "erltd_continuous.py").write_text("")
    calls, rates = [], iter([30.0, 40.0, 36.0, 40.0])

    def fake_run_ours(flags, *_, checkout=speed.ROOT, **__):
        calls.append((checkout, "--compile" in flags))
        return next(rates)

    monkeypatch.setattr(speed, "run_ours", fake_run_ours)
    out = tmp_path / "speed.md"
    monkeypatch.setattr(
        sys,
        "argv",
        ["speed.py", "--with-compile", "--against", str(other), "--only", "d", "d0", "--rounds", "2", "--out", str(out)],
    )
    speed.main()
    assert calls == [(speed.ROOT, True), (str(other), True)] * 2
    table = out.read_text()
    assert f"| (d) / (d0): this checkout's --compile against {other}'s | 0.82 | 0.75, 0.90 |" in table
    assert "(a) ERL-TD" not in table and "(d) / (a)" not in table


def test_every_named_variant_is_a_valid_command_line_of_its_scripts():
    """A variant's flags are only read when a grid starts its jobs: a typo there would cost a grid, so every named
    variant must parse (tyro, as the script's own `__main__`) and pass validate_args for the state script, and for the
    pixel script where all its flags exist there."""
    import tyro

    import erltd_continuous
    import erltd_drq_pixels

    pixel_flags = {"--" + f.name.replace("_", "-") for f in dataclasses.fields(erltd_drq_pixels.Args)}
    checked_pixels = 0  # the pixel script lacks the state-only flags (--noise-per, ...): not every variant runs there
    for flags in run.VARIANTS.values():
        args = tyro.cli(erltd_continuous.Args, args=list(flags))
        erltd_continuous.validate_args(args)
        if all(f in pixel_flags | {"--no-" + f[2:] for f in pixel_flags} for f in flags if f.startswith("--")):
            erltd_drq_pixels.validate_args(tyro.cli(erltd_drq_pixels.Args, args=list(flags)))
            checked_pixels += 1
    assert "authors-flags+tanh-epsilon" in run.VARIANTS and checked_pixels >= 10


def test_drq_codes_learning_rate_is_its_learning_episodes_frames_over_their_durations(tmp_path):
    """DrQ's train.csv has one row per episode end past the random phase, with that episode's duration: frames/s is
    the learning episodes' frames (from the random phase's end) over the sum of their durations."""
    train_csv = tmp_path / "train.csv"
    train_csv.write_text(
        "actor_loss,duration,episode,step\n-1.0,100.0,9.0,9000\n-2.0,150.0,10.0,10000\n-3.0,250.0,11.0,11000\n"
    )
    assert speed.learning_frames_per_second(str(train_csv), 8000, 11000) == pytest.approx(3000 / 500)
    # a log that stops before the window's end (their loop writes an episode when the next one starts) is refused
    with pytest.raises(RuntimeError, match="end at frame 11000, not at the window's end 12000"):
        speed.learning_frames_per_second(str(train_csv), 8000, 12000)
    train_csv.write_text("duration,episode,step\n")
    with pytest.raises(RuntimeError, match="no learning episode"):
        speed.learning_frames_per_second(str(train_csv), 8000, 11000)


def test_drq_codes_speed_run_gets_the_action_repeat_our_pixel_script_uses():
    """DrQ's code is timed at our pixel script's default repeat: PlaNet's for its six domains, 1 outside them."""
    assert speed.action_repeat_of("cartpole-swingup") == 8 and speed.action_repeat_of("walker-walk") == 2
    assert speed.action_repeat_of("hopper-stand") == 1


@pytest.mark.parametrize(
    "flags",
    [
        ["--drq-dir", "."],
        ["--pixels", "--drq-python", sys.executable, "--drq-dir", "."],
        ["--pixels", "--pixel-window", "1500", "--drq-python", sys.executable, "--drq-dir", "DRQ"],
    ],
)
def test_speed_drq_reference_needs_its_python_a_checkout_and_whole_episodes(flags, tmp_path):
    (tmp_path / "train.py").write_text("")
    flags = [str(tmp_path) if f == "DRQ" else f for f in flags]
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "benchmark", "speed.py"), *flags], capture_output=True, text=True
    )
    assert result.returncode == 2 and result.stdout == ""
    assert (
        "error: --drq-python and --drq-dir go together, with --pixels and a --pixel-window of whole episodes" in result.stderr
    )


def test_speed_pixels_pairs_our_drq_mode_with_drqs_code_round_by_round(tmp_path, monkeypatch):
    """--pixels --drq-dir D --only p3 r: our DrQ mode at default rendering (no --fast-render) and DrQ's code from D,
    interleaved, and their ratio per round and its median (the timed runs stood in for)."""
    (tmp_path / "train.py").write_text("")
    calls, rates = [], iter([6.0, 8.0, 9.0, 9.0])

    def fake_run_pixels(flags, env_id, batch_size, window, seed, threads=1, flops=False, fast_render=True):
        calls.append(("ours", tuple(flags), fast_render, window))
        return next(rates)

    def fake_run_drq(python, drq_dir, env_id, batch_size, window, seed, threads=1):
        calls.append(("theirs", drq_dir, batch_size, window))
        return next(rates)

    monkeypatch.setattr(speed, "run_pixels", fake_run_pixels)
    monkeypatch.setattr(speed, "run_drq", fake_run_drq)
    monkeypatch.setattr(speed, "render_ms", lambda env_id, fast: 1.0)
    out = tmp_path / "speed.md"
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "speed.py",
            "--pixels",
            "--drq-python",
            sys.executable,
            "--drq-dir",
            str(tmp_path),
            "--pixel-window",
            "2000",
            "--only",
            "p3",
            "r",
            "--rounds",
            "2",
            "--out",
            str(out),
        ],
    )
    speed.main()
    drq_mode = ("--pop-size", "0", "--num-q", "2", "--backup", "min")
    assert calls == [("ours", drq_mode, False, 2000), ("theirs", str(tmp_path), 32, 2000)] * 2
    table = out.read_text()
    assert "| (p3) / (r): our DrQ mode against DrQ's code, default rendering | 0.88 | 0.75, 1.00 |" in table
    assert "(p1) ERL-TD(DrQ)" not in table


def test_walk_splits_an_ant_checkpoints_return_into_distance_and_reward_terms(tmp_path):
    """benchmark/walk.py on a tiny Ant-v4 run: the x distance is the forward reward's integral (Ant-v4's forward
    reward is the x velocity, dt = 0.05), the survive reward counts the frames, the terms add up to the return, both
    actors are played on the script's evaluation seeds, and the table reads each seed's walk.json."""
    import erltd_continuous as erl
    import walk

    args = erl.Args(
        env_id="Ant-v4",
        total_timesteps=300,
        learning_starts=100,
        buffer_size=1000,
        batch_size=16,
        num_q=2,
        critic_hidden=16,
        critic_layers=1,
        actor_hidden=16,
        pop_size=2,
        distill_steps=1,
        distill_batch_size=8,
        eval_freq=0,
        eval_episodes=1,
        bias_eval_freq=0,
        print_freq=0,
        checkpoint_freq=300,
        seed=3,
        cuda=False,
        log_dir=str(tmp_path / "runs"),
    )
    summary = erl.main(args)
    record = walk.walk(str(tmp_path / "runs" / summary["run_name"] / "checkpoint.pt"), episodes=2)
    assert record["env_id"] == "Ant-v4" and record["frames"] == 300 and set(record["actors"]) == {"rl", "elite"}
    for episodes in record["actors"].values():
        assert [e["seed"] for e in episodes] == [10_003, 10_004]
        for e in episodes:
            assert e["x_distance"] == pytest.approx(0.05 * e["reward_forward"], abs=1e-6)
            assert e["reward_survive"] == e["length"] and e["length"] > 0
            assert e["return"] == pytest.approx(e["reward_forward"] + e["reward_survive"] + e["reward_ctrl"])
    job = tmp_path / "grid" / "Ant-v4" / "erltd" / "seed3"
    job.mkdir(parents=True)
    (job / "walk.json").write_text(json.dumps(record))
    text = walk.table(str(tmp_path / "grid"))
    assert "### Ant-v4 · erltd · rl actor" in text and "### Ant-v4 · erltd · elite actor" in text
    rl_distance = np.mean([e["x_distance"] for e in record["actors"]["rl"]])
    assert f"| seed3 | 300 | {rl_distance:.1f} |" in text


def test_walk_table_regenerates_from_the_committed_walk_jsons():
    """mujoco-300k/walk.md is benchmark/walk.py --table over the jobs' committed walk.json files."""
    import walk

    grid = os.path.join(ROOT, "benchmark", "results", "mujoco-300k")
    committed = open(os.path.join(grid, "walk.md")).read()
    regenerated = walk.table(grid)
    assert regenerated.count("| seed") >= 5 and committed.endswith(regenerated)


def test_the_pixel_profile_accounts_for_every_second_of_an_update_in_its_phases(tmp_path):
    """benchmark/profile_pixels.py: the phases' exclusive times add up to the update's wall time, the encoder's
    passes are each their own phase, and the script's own augmentation is put back."""
    import profile_pixels

    shift = profile_pixels.pixels.random_shift
    out = tmp_path / "profile.json"
    profile_pixels.main(
        ["--batch-sizes", "16", "--updates", "2", "--warmup", "1", "--extra", "--encoder-chunk 8", "--out", str(out)]
    )
    result = json.load(open(out))["results"]["16"]
    phases = result["ms"]
    assert sum(phases.values()) == pytest.approx(result["ms_per_update"], rel=0.05)
    for phase in ("online encoder, forward", "online encoder, forward (no grad)", "target encoder", "augmentation"):
        assert phases[phase] > 0, phase
    assert phases["online encoder, backward (convolutions)"] > 0
    assert profile_pixels.pixels.random_shift is shift


def test_the_pixel_levers_are_each_timed_against_the_current_way_at_every_batch(tmp_path):
    """benchmark/pixel_levers.py: one row per lever and batch, each a finite positive ratio, the table written."""
    import pixel_levers

    out = tmp_path / "levers.md"
    argv = ["--batch-sizes", "2", "3", "--rounds", "2", "--repeats", "1", "--image-size", "24", "--encoder-chunk", "2"]
    results = pixel_levers.main([*argv, "--out", str(out)])
    assert len(results) == 2 * 5 and all(0 < ratio < float("inf") for ratio in results.values())
    assert open(out).read().count("| 3 |") == 5
