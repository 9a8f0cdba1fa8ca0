"""Is a change behaviour-neutral? Fixed-seed tiny runs of both scripts, each's summary and final weights, bitwise.

    python benchmark/neutral.py --record benchmark/results/neutral/summaries.json   # before a refactor
    python benchmark/neutral.py --check benchmark/results/neutral/summaries.json    # after it: exit 1 on any change

Every configuration runs on the CPU with one thread and the deterministic defaults: the defaults, each backup
(mean, var = NT, redq), each mutation (gaussian, distill-authors), no population, no dynamic batch, and a run killed
(SIGKILL) after its first checkpoint and resumed. What is compared: the summary line without its timing and paths
(frames, generations, updates, every evaluation of RL actor and elite, the final return) and a SHA-256 over the
saved model's tensors (RL actor, critic, population). A configuration's name is its key, so a flag that is renamed
only changes the flags below, never the recorded numbers. Bitwise holds on one machine with one set of packages
(another CPU or venv moves the last digits: on 2026-12-17's machine the committed baseline differs for c38dc09 too,
which matched it bitwise on the machine before), so on a new machine record the before from a worktree of the earlier
commit, then check: `--scripts-from ../worktree --record before.json` runs that commit's scripts with this file's
configurations (a configuration added since, like state/erltd-cleanrl, is then compared too).
"""

import argparse
import glob
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

from run import VARIANTS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STATE = [
    "--total-timesteps",
    "1500",
    "--learning-starts",
    "400",
    "--buffer-size",
    "5000",
    "--batch-size",
    "32",
    "--num-q",
    "3",
    "--critic-hidden",
    "32",
    "--critic-layers",
    "1",
    "--actor-hidden",
    "32",
    "--pop-size",
    "3",
    "--distill-steps",
    "2",
    "--distill-batch-size",
    "16",
    "--eval-freq",
    "300",
    "--eval-episodes",
    "2",
    "--bias-eval-freq",
    "500",
    "--print-freq",
    "0",
    "--checkpoint-freq",
    "0",
]
PIXELS = [
    "--env-id",
    "cartpole-swingup",
    "--total-timesteps",
    "2400",
    "--learning-starts",
    "800",
    "--image-size",
    "48",
    "--batch-size",
    "8",
    "--buffer-size",
    "1000",
    "--actor-hidden",
    "16",
    "--critic-hidden",
    "16",
    "--feature-dim",
    "8",
    "--num-q",
    "3",
    "--pop-size",
    "2",
    "--distill-steps",
    "1",
    "--distill-batch-size",
    "4",
    "--eval-freq",
    "800",
    "--eval-episodes",
    "1",
    "--print-freq",
    "0",
    "--fast-render",
    "--checkpoint-freq",
    "0",
]
VARIATIONS = {
    "defaults": [],
    "backup-mean": ["--backup", "mean"],
    "backup-var": ["--backup", "nt"],
    "backup-redq": ["--backup", "redq", "--num-q", "4"],
    "mutation-gaussian": ["--mutation", "gaussian"],
    "mutation-distill-authors": ["--mutation", "distill-authors"],
    "pop-size-0": ["--pop-size", "0"],
    "no-dynamic-batch": ["--no-dynamic-batch"],
}
# the state script alone: ERL-TD on sac-cleanrl's SAC core (run.py's erltd-cleanrl, whose flags the pixel script lacks)
STATE_VARIATIONS = {"erltd-cleanrl": VARIANTS["erltd-cleanrl"]}
SCRIPTS = {"state": ("erltd_continuous.py", STATE, 600), "pixels": ("erltd_drq_pixels.py", PIXELS, 1000)}
VOLATILE = ("learning_sps", "run_name", "model_path")


def command(script, flags, log_dir, root=ROOT):
    return [
        sys.executable,
        "-W",
        "ignore",
        os.path.join(root, script),
        *flags,
        "--threads",
        "1",
        "--no-cuda",
        "--save-model",
        "--log-dir",
        log_dir,
    ]


def summary_of(stdout: str) -> dict:
    return json.loads(next(l for l in stdout.splitlines() if l.startswith("summary "))[len("summary ") :])


def fingerprint(summary: dict) -> dict:
    """The summary without its timing and paths, and a SHA-256 over the saved model's tensors."""
    import torch

    model = torch.load(summary["model_path"], weights_only=True)
    digest = hashlib.sha256()
    for part in ("rl_actor", "critic", "population"):
        for key in sorted(model.get(part) or {}):
            digest.update(f"{part}.{key}".encode())
            digest.update(model[part][key].detach().cpu().contiguous().numpy().tobytes())
    return {**{k: v for k, v in summary.items() if k not in VOLATILE}, "weights_sha256": digest.hexdigest()}


def run(script, flags, log_dir, root=ROOT) -> dict:
    done = subprocess.run(command(script, flags, log_dir, root), capture_output=True, text=True, cwd=root)
    if done.returncode:
        raise SystemExit(f"{script} {' '.join(flags)} failed: {done.stderr.strip().splitlines()[-1:]}")
    return fingerprint(summary_of(done.stdout))


def killed_and_resumed(script, flags, checkpoint_freq, log_dir, root=ROOT) -> dict:
    """The run SIGKILLed as soon as its first checkpoint exists, then resumed to its end."""
    flags = flags + ["--checkpoint-freq", str(checkpoint_freq)]
    killed = subprocess.Popen(
        command(script, flags, log_dir, root), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=root
    )
    found = []
    while not found:
        found = glob.glob(os.path.join(log_dir, "*", "checkpoint.pt"))
        if killed.poll() is not None:
            raise SystemExit(f"{script}: the run ended before its first checkpoint")
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    resumed = subprocess.run(
        [sys.executable, "-W", "ignore", os.path.join(root, script), "--resume", os.path.dirname(found[0])],
        capture_output=True,
        text=True,
        cwd=root,
    )
    if resumed.returncode:
        raise SystemExit(f"{script} --resume failed: {resumed.stderr.strip().splitlines()[-1:]}")
    return fingerprint(summary_of(resumed.stdout))


def fingerprints(only=None, root=ROOT) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind, (script, base, checkpoint_freq) in SCRIPTS.items():
            variations = {**VARIATIONS, **(STATE_VARIATIONS if kind == "state" else {})}
            for name, flags in variations.items():
                key = f"{kind}/{name}"
                if only and key not in only:
                    continue
                out[key] = run(script, base + flags, os.path.join(tmp, key), root)
                print(f"{key}: final_return {out[key]['final_return']}", flush=True)
            key = f"{kind}/killed-and-resumed"
            if not only or key in only:
                out[key] = killed_and_resumed(script, base, checkpoint_freq, os.path.join(tmp, key), root)
                print(f"{key}: final_return {out[key]['final_return']}", flush=True)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--record", help="write the fingerprints to this JSON file")
    group.add_argument("--check", help="compare the fingerprints with this JSON file; exit 1 on any difference")
    parser.add_argument("--only", nargs="+", help="only these keys, e.g. state/defaults pixels/backup-var")
    parser.add_argument(
        "--scripts-from",
        default=ROOT,
        help="run the scripts of this checkout (e.g. a worktree of an earlier commit) with this file's configurations",
    )
    args = parser.parse_args(argv)
    found = fingerprints(args.only, os.path.abspath(args.scripts_from))
    if args.record:
        os.makedirs(os.path.dirname(os.path.abspath(args.record)), exist_ok=True)
        with open(args.record, "w") as f:
            json.dump(found, f, indent=1, sort_keys=True)
        print(f"recorded {len(found)} fingerprints in {args.record}")
        return 0
    with open(args.check) as f:
        recorded = json.load(f)
    differ = [key for key in found if found[key] != recorded.get(key)]
    for key in differ:
        changed = sorted(
            k for k in set(found[key]) | set(recorded.get(key, {})) if found[key].get(k) != recorded.get(key, {}).get(k)
        )
        print(f"DIFFERS {key}: {', '.join(changed)}")
    print(f"{len(found) - len(differ)} of {len(found)} bitwise identical to {args.check}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
