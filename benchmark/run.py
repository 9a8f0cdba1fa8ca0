"""Run a grid of env ids x seeds x named variants of the ERL-TD scripts, each job a subprocess of the script.

    python benchmark/run.py --env-ids Hopper-v4 Walker2d-v4 --seeds 1 2 3 --variants erltd sac \
        --total-timesteps 30000 --extra "--critic-hidden 256 --critic-layers 2" --workers 2 --out benchmark/out/grid

By default the jobs go to a local pool of `--workers` processes, each job with `--threads` torch threads. With
`--ray` (a local Ray) or `--ray-address ADDRESS` (a cluster) the same jobs become Ray tasks asking for
`--threads` CPUs and `--gpus` GPUs each; the repository's tracked files (`git ls-files`, without the committed
results) are shipped to the workers as Ray's working_dir, whatever else lies in the checkout, and every
job's TensorBoard files and log come back to `--out`, so no shared file system is needed.

Every job has its folder `<out>/<env>/<variant>/seed<k>/` with `log.txt`, its TensorBoard run under `runs/` and,
once it has succeeded, `done.json` (the script's final summary). A job with `done.json` is never rerun: to resume
a grid, run the same command again. A job without `done.json` whose run folder holds a `checkpoint.pt` (the
scripts write one every `--checkpoint-freq` frames and on SIGINT/SIGTERM) continues from it with `--resume`, its
log appended to `log.txt`; one without a checkpoint starts again clean, its partial run removed (and named in its
log), so that a table never reads two runs of one seed. A failed job (non-zero exit, e.g. the NaN guard, or a summary
that is not strict JSON) is reported with its log path and does not stop the others.

With Ray, a job runs in a scratch folder of its worker and its files come back when it ends, so a job whose worker
is lost restarts from scratch. `--ray-shared-out` runs every job in its own folder under `--out` instead: give an
`--out` that every node mounts at the same path (NFS, a cluster file system), and lost or interrupted jobs resume
from their checkpoints as on the local pool.
Read the results with `benchmark/report.py <out>`.

The variant `cleanrl` runs CleanRL's own SAC (`--cleanrl-script`, e.g. a checkout's cleanrl/sac_continuous_action.py,
with `--cleanrl-python` from a venv that has its dependencies: gymnasium 0.29.1) as the reference, with the same
env, seed, frames and threads (OMP_NUM_THREADS) and `--cleanrl-extra` flags; its TensorBoard run lands in the job's
`runs/` under the name `<env>__cleanrl__<seed>__<time>`. Compare it with `sac-cleanrl`, our SAC mode on CleanRL's
schedule, networks and learning rates (local pool only).

The variant `authors` runs the authors' own ERL-TD code (`--authors-dir`, a checkout of 2019cyf/ERL-TD, unmodified)
through benchmark/authors_compat.py with `--authors-python` from a venv that has numpy<2, gymnasium, mujoco, torch,
scipy, fastrand and tensorboard, at their defaults with the grid's env, seed and frames (`--authors-extra` adds
their own flags); its test returns land as `eval/rl_return` in the job's `runs/<env>__authors__<seed>__<time>`
(local pool only; their code has no checkpoint, so an interrupted job restarts).

The variant `drq-authors` runs DrQ's own code (`--drq-dir`, a checkout of denisyarats/drq, unmodified) through
benchmark/drq_compat.py with `--drq-python` from a venv that has torch, dm_control, gymnasium, kornia,
scikit-image, scipy, termcolor, imageio, omegaconf and tensorboard, at their config.yaml with the grid's env, seed,
frames, threads and the batch size of `--extra` (`--drq-extra` adds drq_compat.py flags, e.g. the evaluation
schedule); its evaluations land as `eval/return` in the job's `runs/<env>__drq-authors__<seed>__<time>`, and an
interrupted job resumes from the compat's checkpoint of their Workspace (local pool only).

Every reference job's folder gets a `provenance.json` written by the reference's own python
(benchmark/provenance.py): its code's commit and a digest of any change to it, this project's commit, the versions;
our scripts write theirs into their run folders.
"""

import argparse
import concurrent.futures
import json
import os
import re
import shlex
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STATE_SCRIPT, PIXEL_SCRIPT = "erltd_continuous.py", "erltd_drq_pixels.py"

# Named variants: script flags on top of each script's defaults (ERL-TD). The paper's ablations and baselines.
VARIANTS = {
    "erltd": [],
    "sac": ["--pop-size", "0", "--num-q", "2", "--backup", "min"],  # the SAC baseline (on pixels: plain DrQ)
    # SAC mode on CleanRL's sac_continuous_action.py settings (give its size with --extra "--critic-hidden 256
    # --critic-layers 2"); everything else there (batch 256, tau, gamma, alpha_0 = 1) is already the same
    "sac-cleanrl": [
        "--pop-size",
        "0",
        "--num-q",
        "2",
        "--backup",
        "min",
        "--q-lr",
        "1e-3",
        "--policy-lr",
        "3e-4",
        "--alpha-lr",
        "1e-3",
        "--policy-delay-compensation",
        "--target-frequency",
        "1",
        "--next-action-actor",
        "online",
        "--actor-q",
        "min",
        "--critic-norm",
        "none",
        "--critic-activation",
        "relu",
        "--actor-log-std",
        "tanh",
        "--max-grad-norm",
        "0",
    ],
    # ERL-TD (population, K = 4 TV critics, distillation, mean-Q actor) on sac-cleanrl's SAC core: its learning
    # rates, temperature schedule, target updates, a' from the actor, plain ReLU critics, tanh log-std, no clipping
    "erltd-cleanrl": [
        "--q-lr",
        "1e-3",
        "--policy-lr",
        "3e-4",
        "--alpha-lr",
        "1e-3",
        "--policy-delay-compensation",
        "--target-frequency",
        "1",
        "--next-action-actor",
        "online",
        "--critic-norm",
        "none",
        "--critic-activation",
        "relu",
        "--actor-log-std",
        "tanh",
        "--max-grad-norm",
        "0",
    ],
    "tv": ["--backup", "tv"],  # Fig. 7(b)
    "mean": ["--backup", "mean"],  # Fig. 7(b) NV
    "var": ["--backup", "nt"],  # Fig. 7(b) NT
    "double-q": ["--backup", "min", "--num-q", "2"],  # Fig. 8
    "redq": ["--backup", "redq", "--num-q", "10"],  # Fig. 8
    "distill": ["--mutation", "distill"],  # Fig. 7(a)
    "gaussian": ["--mutation", "gaussian"],  # Fig. 7(a)
    "distill-authors": ["--mutation", "distill-authors"],
    # every behaviour of the authors' code that is a flag of ours (their defaults are ours otherwise): their mutation,
    # one noise z per batch, an actor step with every update of the RL actor's episode
    "authors-flags": ["--mutation", "distill-authors", "--noise-per", "batch", "--episode-actor-steps", "every-update"],
    # each of authors-flags' two SAC-side behaviours alone (distill-authors is the third)
    "noise-per-batch": ["--noise-per", "batch"],
    "every-update-actor-steps": ["--episode-actor-steps", "every-update"],
    # and their log pi: the tanh correction with 1e-7 inside the log
    "authors-flags+tanh-epsilon": [
        "--mutation",
        "distill-authors",
        "--noise-per",
        "batch",
        "--episode-actor-steps",
        "every-update",
        "--tanh-correction",
        "epsilon",
    ],
    **{f"k{k}": ["--num-q", str(k)] for k in (2, 3, 4, 5)},  # Fig. 7(c)
}
# sac-cleanrl with one of the authors' settings switched back on at a time (which of them makes SAC start late)
AUTHORS_SETTINGS = {
    "log-std-clamp": ["--actor-log-std", "clamp"],
    "target-actor": ["--next-action-actor", "target"],
    "layernorm-leaky-critics": ["--critic-norm", "layernorm", "--critic-activation", "leaky_relu"],
    "mean-q-actor": ["--actor-q", "mean"],
    "authors-lrs": ["--q-lr", "6e-4", "--policy-lr", "6e-4"],
    "authors-temperature": ["--alpha-lr", "3e-4", "--no-policy-delay-compensation"],
    "grad-clip": ["--max-grad-norm", "10"],
    "target-every-actor-step": ["--target-frequency", "0"],
}
VARIANTS.update({f"sac-cleanrl+{name}": VARIANTS["sac-cleanrl"] + flags for name, flags in AUTHORS_SETTINGS.items()})
# the chain from sac-cleanrl to erltd-cleanrl, one change a link (chain-300k), and the mutation on that core
VARIANTS.update(
    {
        "sac-cleanrl+tv-critics": VARIANTS["sac-cleanrl"] + ["--num-q", "4", "--backup", "tv", "--actor-q", "mean"],
        "erltd-cleanrl+fixed-batch": VARIANTS["erltd-cleanrl"] + ["--no-dynamic-batch"],
        "erltd-cleanrl+gaussian": VARIANTS["erltd-cleanrl"] + ["--mutation", "gaussian"],
    }
)


def script_for(env_id: str) -> str:
    """DMC tasks are written `domain-task` (pixel script); gymnasium ids end in `-v<N>` (state script)."""
    return STATE_SCRIPT if re.search(r"-v\d+$", env_id) else PIXEL_SCRIPT


def job_dir(out, env_id, variant, seed):
    return os.path.join(out, env_id, variant, f"seed{seed}")


def job_command(env_id, variant, seed, flags, total_timesteps, threads, extra):
    cmd = [
        os.path.join(ROOT, script_for(env_id)),
        "--env-id",
        env_id,
        "--seed",
        str(seed),
        "--exp-name",
        variant,
        "--log-dir",
        "runs",
        "--threads",
        str(threads),
    ]
    if total_timesteps:
        cmd += ["--total-timesteps", str(total_timesteps)]
    return cmd + extra + flags  # the variant's own flags come last and win over --extra


def cleanrl_command(python, script, env_id, seed, total_timesteps, extra):
    cmd = [python, script, "--env-id", env_id, "--seed", str(seed), "--exp-name", "cleanrl", "--no-cuda"]
    return cmd + (["--total-timesteps", str(total_timesteps)] if total_timesteps else []) + extra


def authors_command(python, authors_dir, env_id, seed, total_timesteps, extra):
    compat = os.path.join(ROOT, "benchmark", "authors_compat.py")
    return [
        python,
        compat,
        "--authors-dir",
        authors_dir,
        "--total-timesteps",
        str(total_timesteps or 1_000_000),
        "--exp-name",
        "authors",
        "--log-dir",
        "runs",
        "--",
        f"-env={env_id}",
        f"-seed={seed}",
        *extra,
    ]


def drq_command(python, drq_dir, env_id, seed, total_timesteps, batch_size, extra):
    compat = os.path.join(ROOT, "benchmark", "drq_compat.py")
    cmd = [
        python,
        compat,
        "--drq-dir",
        drq_dir,
        "--env-id",
        env_id,
        "--seed",
        str(seed),
        "--total-timesteps",
        str(total_timesteps or 500_000),
        "--exp-name",
        "drq-authors",
        "--log-dir",
        "runs",
    ]
    return cmd + (["--batch-size", str(batch_size)] if batch_size else []) + extra


REFERENCES = ("cleanrl", "authors", "drq-authors")  # variants that run someone else's code, not one of our scripts
DRQ_CHECKPOINT = os.path.join("drq_workspace", "checkpoint.pt")  # drq_compat.py's, in the job folder


def write_reference_provenance(cmd, workdir, code_dir, threads, resumed_from=None):
    """Appends this process's record to a reference job's provenance.json, as our scripts do: one record for the
    start and one for each resume (`resumed_from`: the checkpoint it continues), each written by the reference's own
    python (its versions, not ours), so that a job continued on other software says so."""
    script = os.path.join(ROOT, "benchmark", "provenance.py")
    printed = subprocess.run(
        [cmd[0], script, "--code-dir", code_dir, "--threads", str(threads or 1)], capture_output=True, text=True, check=False
    ).stdout
    try:
        record = json.loads(printed)
    except ValueError:  # their python could not run it: say so in the record rather than lose the job's others
        record = {"error": f"benchmark/provenance.py printed no record with {cmd[0]}"}
    path = os.path.join(workdir, "provenance.json")
    records = []
    if resumed_from is not None and os.path.isfile(path):
        with open(path) as f:
            records = json.load(f)
        records = records if isinstance(records, list) else [records]  # a job recorded before records were listed
    records.append({**record, "resumed_from": resumed_from})
    with open(path, "w") as f:
        json.dump(records, f, indent=1)


def extra_value(extra, flag):
    """The value that --extra gives `flag` (the last one), or None: a reference takes the grid's batch size."""
    values = [extra[i + 1] for i in range(len(extra) - 1) if extra[i] == flag]
    return values[-1] if values else None


def latest_checkpoint(workdir):
    """The run folder (relative to `workdir`) of the newest `runs/*/checkpoint.pt` in a job folder, or None."""
    found = [
        os.path.join(folder, "checkpoint.pt")
        for folder, _, names in os.walk(os.path.join(workdir, "runs"))
        if "checkpoint.pt" in names
    ]
    return os.path.relpath(os.path.dirname(max(found, key=os.path.getmtime)), workdir) if found else None


def strict_summary(text):
    """The script's summary line as JSON; NaN or infinity (not JSON) make the job count as failed."""

    def refuse(constant):
        raise ValueError(f"summary holds {constant}")

    try:
        return json.loads(text, parse_constant=refuse)
    except ValueError:
        return None


def run_job(cmd, workdir, threads=None, reference="cleanrl", code_dir=None):
    """Run one job in `workdir` (its log goes to log.txt); returns (exit code, the script's summary or None).
    A job that is not one of our scripts (a reference: CleanRL's, the authors' or DrQ's code) has no summary line: its
    summary records the reference and the command, once it exited 0 and left a TensorBoard run; its provenance.json
    is written first, by its own python, with the commit of `code_dir` (its checkout)."""
    os.makedirs(workdir, exist_ok=True)
    ours = os.path.basename(cmd[0]) in (STATE_SCRIPT, PIXEL_SCRIPT)
    resume = latest_checkpoint(workdir) if ours else None
    if resume:  # an interrupted or lost job: continue it (the checkpoint holds its arguments)
        cmd = cmd + ["--resume", resume]
    elif reference == "drq-authors" and os.path.isfile(os.path.join(workdir, DRQ_CHECKPOINT)):
        resume = DRQ_CHECKPOINT  # drq_compat.py's checkpoint of their Workspace
        cmd = cmd + ["--resume"]
    partial = []
    if not resume:  # nothing to continue from: start clean, never beside a partial run (report.py reads every run)
        import shutil

        runs = os.path.join(workdir, "runs")
        partial = [os.path.join("runs", name) for name in sorted(os.listdir(runs))] if os.path.isdir(runs) else []
        for name in os.listdir(workdir):
            if os.path.isdir(os.path.join(workdir, name)):
                shutil.rmtree(os.path.join(workdir, name))
                if name != "runs":
                    partial.append(name)
    if not ours:
        write_reference_provenance(cmd, workdir, code_dir or os.path.dirname(os.path.abspath(cmd[1])), threads, resume)
    env = dict(os.environ)
    if not ours:  # CleanRL: its package on the path, torch's threads from OMP_NUM_THREADS
        env["PYTHONPATH"] = os.path.dirname(os.path.dirname(os.path.abspath(cmd[1])))
        env["OMP_NUM_THREADS"] = str(threads or 1)
    with open(os.path.join(workdir, "log.txt"), "a" if resume else "w") as log:
        if resume:
            log.write(f"\n[benchmark/run.py] resuming from {resume if not ours else resume + '/checkpoint.pt'}\n")
            log.flush()
        if partial:
            log.write(f"[benchmark/run.py] no checkpoint to resume from: removed {', '.join(partial)}; starting again\n")
            log.flush()
        rc = subprocess.run(
            [sys.executable, "-W", "ignore", *cmd] if ours else cmd, stdout=log, stderr=subprocess.STDOUT, cwd=workdir, env=env
        ).returncode
    if not ours:
        has_events = any(
            n.startswith("events.out.tfevents") for _, _, ns in os.walk(os.path.join(workdir, "runs")) for n in ns
        )
        return rc, ({"reference": reference, "command": cmd} if rc == 0 and has_events else None)
    summary = None
    with open(os.path.join(workdir, "log.txt")) as log:
        for line in log:
            if line.startswith("summary "):
                summary = strict_summary(line[len("summary ") :])
    return rc, summary


def run_job_on_ray_worker(cmd, shared_workdir=None):
    """Ray task body: run the job in a scratch folder on the worker (or in `shared_workdir`, a folder that every
    node sees, where it can resume), with the script from the copy of the repository that Ray unpacked as the
    task's working directory; return its exit code, summary and files (none from a shared folder)."""
    import shutil
    import tempfile

    cmd = [os.path.join(os.getcwd(), os.path.basename(cmd[0]))] + cmd[1:]
    if shared_workdir:
        return (*run_job(cmd, shared_workdir), {})
    workdir = tempfile.mkdtemp(prefix="erltd-job-")
    try:
        rc, summary = run_job(cmd, workdir)
        files = {}
        for folder, _, names in os.walk(workdir):
            for name in names:
                path = os.path.join(folder, name)
                with open(path, "rb") as f:
                    files[os.path.relpath(path, workdir)] = f.read()
        return rc, summary, files
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def repository_files(root=ROOT):
    """What Ray ships to its workers: the repository's tracked files (`git ls-files`), never a virtual environment,
    run folders or anything else untracked in the checkout, and not the committed results; outside a git checkout,
    the two scripts, the requirements and benchmark/*.py."""
    try:
        listed = subprocess.run(["git", "-C", root, "ls-files", "-z"], capture_output=True, check=True).stdout
        files = [name for name in listed.decode().split("\0") if name]
    except (OSError, subprocess.CalledProcessError):
        files = [STATE_SCRIPT, PIXEL_SCRIPT, "requirements.txt", "benchmark/requirements.txt"]
        files += [os.path.join("benchmark", n) for n in os.listdir(os.path.join(root, "benchmark")) if n.endswith(".py")]
    return sorted(f for f in files if not f.startswith("benchmark/results/") and os.path.isfile(os.path.join(root, f)))


def shipped_tree(root=ROOT) -> str:
    """A temporary folder holding a copy of repository_files(root): Ray's working_dir."""
    import shutil
    import tempfile

    tree = tempfile.mkdtemp(prefix="erltd-ray-")
    for name in repository_files(root):
        os.makedirs(os.path.dirname(os.path.join(tree, name)), exist_ok=True)
        shutil.copy2(os.path.join(root, name), os.path.join(tree, name))
    return tree


def finish(workdir, rc, summary):
    if rc == 0 and summary is not None:
        with open(os.path.join(workdir, "done.json"), "w") as f:
            json.dump(summary, f)
        return True
    return False


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-ids", nargs="+", default=["Hopper-v4"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument(
        "--variants",
        nargs="+",
        default=["erltd", "sac"],
        help=f"named variants ({', '.join(VARIANTS)}) or NAME='FLAGS' for a new one",
    )
    parser.add_argument("--total-timesteps", type=int, default=0, help="frames per job (0: the script's default)")
    parser.add_argument("--extra", default="", help="flags added to every job, e.g. '--critic-hidden 256'")
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmark", "out", "grid"))
    parser.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1) // 2), help="local pool size")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (and Ray CPUs) per job")
    parser.add_argument("--gpus", type=float, default=0.0, help="GPUs per job (Ray only; the scripts pick CUDA)")
    parser.add_argument("--ray", action="store_true", help="run the jobs as tasks of a local Ray")
    parser.add_argument("--ray-address", help="address of a Ray cluster (implies --ray)")
    parser.add_argument(
        "--ray-shared-out",
        action="store_true",
        help="Ray jobs run in their folders under --out, which every node must mount at the same path; "
        "then lost or interrupted jobs resume from their checkpoints",
    )
    parser.add_argument("--progress-every", type=float, default=30.0, help="seconds between progress lines")
    parser.add_argument("--cleanrl-python", help="python of the venv that runs CleanRL (for the variant cleanrl)")
    parser.add_argument("--cleanrl-script", help="CleanRL's sac_continuous_action.py (for the variant cleanrl)")
    parser.add_argument("--cleanrl-extra", default="", help="flags of every cleanrl job, e.g. '--learning-starts 5000'")
    parser.add_argument("--authors-python", help="python of the venv that runs the authors' code (variant authors)")
    parser.add_argument("--authors-dir", help="a checkout of 2019cyf/ERL-TD (for the variant authors)")
    parser.add_argument("--authors-extra", default="", help="run_re2.py flags of every authors job, e.g. '-pop_size=5'")
    parser.add_argument("--drq-python", help="python of the venv that runs DrQ's code (variant drq-authors)")
    parser.add_argument("--drq-dir", help="a checkout of denisyarats/drq (for the variant drq-authors)")
    parser.add_argument(
        "--drq-extra",
        default="",
        help="drq_compat.py flags of every drq-authors job, e.g. '--eval-freq 10000' (the batch size: --extra's)",
    )
    args = parser.parse_args(argv)

    variants = {}
    for spec in args.variants:
        name, _, flags = spec.partition("=")
        if name == "cleanrl":
            if not (args.cleanrl_python and args.cleanrl_script and os.path.isfile(args.cleanrl_script)):
                parser.error("the variant cleanrl needs --cleanrl-python and an existing --cleanrl-script")
            if args.ray or args.ray_address:
                parser.error("the variant cleanrl runs on the local pool only (drop --ray)")
            variants[name] = None
        elif name == "authors":
            if not (args.authors_python and args.authors_dir and os.path.isfile(os.path.join(args.authors_dir, "run_re2.py"))):
                parser.error("the variant authors needs --authors-python and an --authors-dir that holds run_re2.py")
            if args.ray or args.ray_address:
                parser.error("the variant authors runs on the local pool only (drop --ray)")
            variants[name] = None
        elif name == "drq-authors":
            if not (args.drq_python and args.drq_dir and os.path.isfile(os.path.join(args.drq_dir, "train.py"))):
                parser.error("the variant drq-authors needs --drq-python and a --drq-dir that holds train.py")
            if args.ray or args.ray_address:
                parser.error("the variant drq-authors runs on the local pool only (drop --ray)")
            variants[name] = None
        elif flags:
            variants[name] = shlex.split(flags)
        elif name in VARIANTS:
            variants[name] = VARIANTS[name]
        else:
            parser.error(f"unknown variant {name!r}: use one of {', '.join(VARIANTS)} or define it as NAME='FLAGS'")
    for env_id in args.env_ids:
        if not os.path.isfile(os.path.join(ROOT, script_for(env_id))):
            parser.error(f"--env-ids {env_id} needs {script_for(env_id)}, which this checkout does not have")
    extra = shlex.split(args.extra)

    jobs, skipped = [], 0
    for env_id in args.env_ids:
        for name, flags in variants.items():
            for seed in args.seeds:
                workdir = job_dir(args.out, env_id, name, seed)
                if os.path.isfile(os.path.join(workdir, "done.json")):
                    skipped += 1
                    continue
                code_dir = None
                if name == "authors":
                    code_dir = os.path.abspath(args.authors_dir)
                    cmd = authors_command(
                        args.authors_python, code_dir, env_id, seed, args.total_timesteps, shlex.split(args.authors_extra)
                    )
                elif name == "drq-authors":
                    code_dir = os.path.abspath(args.drq_dir)
                    cmd = drq_command(
                        args.drq_python,
                        code_dir,
                        env_id,
                        seed,
                        args.total_timesteps,
                        extra_value(extra, "--batch-size"),
                        shlex.split(args.drq_extra),
                    )
                    cmd += ["--threads", str(args.threads)]
                elif flags is None:
                    cmd = cleanrl_command(
                        args.cleanrl_python,
                        args.cleanrl_script,
                        env_id,
                        seed,
                        args.total_timesteps,
                        shlex.split(args.cleanrl_extra),
                    )
                else:
                    cmd = job_command(env_id, name, seed, flags, args.total_timesteps, args.threads, extra)
                jobs.append((workdir, cmd, name if name in REFERENCES else None, code_dir))
    print(f"{len(jobs)} jobs to run, {skipped} already done (in {args.out})", flush=True)
    start, done, failed = time.time(), 0, []

    def progress(running):
        elapsed = int(time.time() - start)
        print(
            f"[{elapsed // 3600}h{elapsed % 3600 // 60:02d}m{elapsed % 60:02d}s] done {done}/{len(jobs)}, "
            f"running {running}, failed {len(failed)}",
            flush=True,
        )

    def record(workdir, rc, summary):
        nonlocal done
        if finish(workdir, rc, summary):
            done += 1
        else:
            failed.append(workdir)
            print(f"FAILED (exit {rc}): {os.path.join(workdir, 'log.txt')}", flush=True)

    if jobs and (args.ray or args.ray_address):  # a grid whose jobs are all done starts no Ray
        import shutil

        import ray
        from ray import cloudpickle

        cloudpickle.register_pickle_by_value(sys.modules[run_job.__module__])  # workers need not import this file
        tree = shipped_tree()  # the tracked files only: whatever else lies in the checkout stays here
        ray.init(address=args.ray_address, runtime_env={"working_dir": tree}, log_to_driver=False)
        remote = ray.remote(num_cpus=args.threads, num_gpus=args.gpus)(run_job_on_ray_worker)
        pending = {
            remote.remote(cmd, os.path.abspath(workdir) if args.ray_shared_out else None): workdir
            for workdir, cmd, _, _ in jobs
        }
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=args.progress_every)
            for ref in ready:
                workdir = pending.pop(ref)
                try:
                    rc, summary, files = ray.get(ref)
                except Exception as error:  # a worker lost or a task crashed: report it like a failed job
                    rc, summary, files = -1, None, {"log.txt": str(error).encode()}
                for rel, data in files.items():
                    os.makedirs(os.path.dirname(os.path.join(workdir, rel)), exist_ok=True)
                    with open(os.path.join(workdir, rel), "wb") as f:
                        f.write(data)
                record(workdir, rc, summary)
            progress(len(pending))
        ray.shutdown()
        shutil.rmtree(tree, ignore_errors=True)
    elif jobs:
        with concurrent.futures.ThreadPoolExecutor(args.workers) as pool:
            pending = {
                pool.submit(run_job, cmd, workdir, args.threads, reference or "cleanrl", code_dir): workdir
                for workdir, cmd, reference, code_dir in jobs
            }
            while pending:
                finished, _ = concurrent.futures.wait(
                    pending, timeout=args.progress_every, return_when=concurrent.futures.FIRST_COMPLETED
                )
                for future in finished:
                    workdir = pending.pop(future)
                    try:
                        record(workdir, *future.result())
                    except OSError as error:  # the job could not even start: report it like a failed job
                        print(f"could not run the job in {workdir}: {error}", flush=True)
                        record(workdir, -1, None)
                progress(min(len(pending), args.workers))
    print(f"grid finished: {done} done, {len(failed)} failed, {skipped} skipped as already done", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
