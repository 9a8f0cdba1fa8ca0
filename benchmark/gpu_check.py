"""The CUDA path of both scripts, checked and timed in one prepared run on a GPU machine (two calls: state, pixels).

    python benchmark/gpu_check.py --dry-run --out benchmark/out/gpu           # here, on a CPU: checks the plan
    python benchmark/gpu_check.py --download                                  # here: the wheels into .whl/
    python benchmark/gpu_check.py --part state --out $OUT --budget-s 480      # there, after installing .whl/
    python benchmark/gpu_check.py --part pixels --out $OUT --budget-s 480

A GPU machine of this workplace has PyTorch + CUDA, numpy and tensorboard but not gymnasium, mujoco, dm-control or
tyro, and nothing can be fetched there: `WHEELS` lists what travels as wheels (CPython 3.12, manylinux), pinned to
the versions this project's venv runs. Each part writes `<out>/gpu_check_<part>.json` and `.md` and one log per run:
  1. versions: torch, CUDA, the device's name and the carried packages;
  2. correctness: one critic and one actor/temperature update of the real learner (`update`) on the same weights
     and the same batch on CPU and on CUDA, every random draw made on the CPU (`RandomOnCPU`) so that both see the
     same numbers, TF32 off; the losses and the updated weights must agree within `TOLERANCE`; then a 2,000-frame
     tiny run of the script on CUDA must finish with finite losses (its NaN guard stops it otherwise), eager and
     (state) --compile;
  3. speed (learning-phase frames/s, benchmark/speed.py's runs, one after another on the same card): state ERL-TD
     and SAC mode at 256 x 2 critics, ERL-TD at the authors' defaults (K = 4, 3 x 512) as seconds per 10,000
     frames beside the paper's Table 2 (853.74 s, RTX 3090), each eager and --compile, and our SAC mode on CleanRL's
     settings (benchmark/run.py's sac-cleanrl) as the same-card reference; pixels: ERL-TD(DrQ) and DrQ mode at the
     paper's batch 512 on cartpole-swingup, EGL rendering on the GPU;
  4. (pixels) one ERL-TD(DrQ) run on cartpole-swingup at the paper's settings, its frame budget sized from the
     measured speed to fit what is left of --budget-s, with five evaluations.
`--dry-run` (any machine, no GPU): checks that every package the GPU runs import and that the image lacks is
listed in WHEELS, that every command it would run parses with the scripts' own argument checks, and runs the
correctness step on CPU against CPU.
"""

import argparse
import contextlib
import datetime
import importlib
import importlib.metadata
import json
import math
import os
import re
import subprocess
import sys
import time
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmark"))

# What the GPU machine needs and its image lacks (KINDS.md's package list, read there on 2026-11-17), per part.
WHEELS = {
    "state": [
        "gymnasium==1.4.0",
        "farama-notifications==0.0.6",
        "mujoco==4.1.0",
        "mujoco-core==4.1.0",
        "pyopengl==4.0.0",
        "glfw==2.11.1",
        "tyro==1.0.17",
        "typeguard==4.7.0",
        "docstring-parser==0.18.0",
    ],
}
WHEELS["pixels"] = WHEELS["state"] + ["dm-control==1.0.53", "dm-env==2.0", "dm-tree==0.1.10"]
# Required by a listed package's metadata but never imported by these runs: left behind to stay inside 64 MiB.
LEFT_BEHIND = {
    "mujoco-studio": "mujoco's interactive viewer; `import mujoco` and its renderer run without it",
    "websockets": "needed by mujoco-studio only",
    "mujoco-studio-wasm": "needed by mujoco-studio only",
    "labmaze": "dm_control.locomotion's mazes; dm_control.suite never imports it",
}
SLIM = {"dm-control": ("dm_control/locomotion/", "dm_control/blender/")}  # 39 of its 56 MB; suite needs neither
IMAGE_HAS = set(
    """absl-py attrs cloudpickle etils filelock fsspec importlib-resources jinja2 lxml markupsafe mpmath
networkx numpy packaging pillow protobuf pyparsing requests rich scipy setuptools six sympy tensorboard torch tqdm
typing-extensions wrapt zipp""".split()
)  # the part of the image's list that the listed packages require
MODULES = {"state": ["gymnasium", "mujoco", "tyro"], "pixels": ["gymnasium", "mujoco", "tyro", "dm_control"]}
PLATFORMS = [
    "manylinux_2_17_x86_64",
    "manylinux2014_x86_64",
    "manylinux_2_24_x86_64",
    "manylinux_2_27_x86_64",
    "manylinux_2_28_x86_64",
    "manylinux1_x86_64",
]
TOLERANCE = {"rtol": 1e-4, "atol": 1e-5}  # float32, TF32 off: what reordered sums on another device may change
TABLE_2_SECONDS = 853.74  # the paper's ERL-TD on Hopper, seconds per 10,000 frames on an RTX 3090


def normalised(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def missing_wheels(part: str) -> list:
    """Packages that the part's modules need (this machine's installed metadata, markers read for Linux/CPython
    3.12), that the image lacks and that WHEELS does not list nor LEFT_BEHIND explain."""
    from packaging.markers import default_environment
    from packaging.requirements import Requirement

    environment = dict(
        default_environment(),
        python_version="3.12",
        python_full_version="3.12.3",
        sys_platform="linux",
        platform_system="Linux",
        extra="",
    )
    listed = {normalised(w.split("==")[0]) for w in WHEELS[part]}
    distributions = importlib.metadata.packages_distributions()
    todo = [distributions[m][0] for m in MODULES[part]]
    seen, missing = set(), []
    while todo:
        name = normalised(todo.pop())
        if name in seen or name in IMAGE_HAS or name in LEFT_BEHIND:
            continue
        seen.add(name)
        if name not in listed:
            missing.append(name)
        for requirement in importlib.metadata.distribution(name).requires or []:
            requirement = Requirement(requirement)
            if requirement.marker is None or requirement.marker.evaluate(environment):
                todo.append(requirement.name)
    return sorted(missing)


def download(folder: str) -> None:
    """Every listed wheel for CPython 3.12 on x86-64 Linux into `folder`; dm-control slimmed (SLIM)."""
    names = sorted(set(WHEELS["pixels"]))
    platforms = [f"--platform={p}" for p in PLATFORMS]
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "download",
            "--quiet",
            "--no-deps",
            "--only-binary=:all:",
            "--python-version",
            "3.12",
            "--implementation",
            "cp",
            *platforms,
            "-d",
            folder,
            *names,
        ],
        check=True,
    )
    for name, drop in SLIM.items():
        for wheel in os.listdir(folder):
            if normalised(wheel.split("-")[0]) == name and not wheel.endswith(".slim"):
                slim_wheel(os.path.join(folder, wheel), drop)


def slim_wheel(path: str, drop) -> None:
    """Rewrite the wheel at `path` without the files under the prefixes `drop` (and their RECORD lines)."""
    tmp = path + ".tmp"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename.startswith(tuple(drop)):
                continue
            data = src.read(item)
            if item.filename.endswith(".dist-info/RECORD"):
                data = b"".join(
                    line for line in data.splitlines(keepends=True) if not line.startswith(tuple(d.encode() for d in drop))
                )
            dst.writestr(item, data)
    os.replace(tmp, path)


def wheels_for(part: str, folder: str) -> list:
    """The wheel files of `folder` that the part installs (by name and version)."""
    wanted = {(normalised(w.split("==")[0]), w.split("==")[1]) for w in WHEELS[part]}
    return sorted(
        os.path.join(folder, f)
        for f in os.listdir(folder)
        if f.endswith(".whl") and (normalised(f.split("-")[0]), f.split("-")[1]) in wanted
    )


# ---------------------------------------------------------------- correctness: one update on two devices
class RandomOnCPU:
    """Inside this context every torch random draw (randn, randn_like, randint, randperm) is made on the CPU by the
    CPU generator, then moved to the device asked for: the same numbers on any device."""

    DRAWS = ("randn", "randn_like", "randint", "randperm", "rand", "rand_like")

    def __init__(self):
        import torch
        from torch.overrides import TorchFunctionMode

        draws = {getattr(torch, name) for name in self.DRAWS}

        class Mode(TorchFunctionMode):
            def __torch_function__(self, func, types, args=(), kwargs=None):
                kwargs = dict(kwargs or {})
                if func not in draws:
                    return func(*args, **kwargs)
                if func.__name__.endswith("_like"):
                    return func(args[0].cpu(), *args[1:], **kwargs).to(args[0].device)
                device = kwargs.pop("device", None)
                out = func(*args, **kwargs)  # inside its own handler the mode is off: a plain CPU draw
                return out if device is None else out.to(device)

        self.mode = Mode()

    def __enter__(self):
        self.mode.__enter__()
        return self

    def __exit__(self, *exc):
        return self.mode.__exit__(*exc)


def state_learner(device):
    """ERL-TD's learner (K = 4 TV critics, 2 x 64) with 400 fixed transitions, identical weights on any device."""
    import numpy as np
    import torch

    import erltd_continuous as erl

    args = erl.Args(num_q=4, critic_hidden=64, critic_layers=2, actor_hidden=64, batch_size=64, cuda=False)
    data = np.random.default_rng(0)
    obs_dim, act_dim = 11, 3
    build = lambda dev: erl.EnsembleSAC(
        obs_dim,
        act_dim,
        -np.ones(act_dim),
        np.ones(act_dim),
        args,
        erl.ReplayBuffer(1000, obs_dim, act_dim, args.sigma_history_len, dev),
        dev,
    )
    torch.manual_seed(0)
    reference = build(torch.device("cpu"))
    sac = build(torch.device(device))
    for name in ("actor", "actor_target", "critic", "critic_target"):
        getattr(sac, name).load_state_dict(getattr(reference, name).state_dict())
    sac.buffer.add(
        data.normal(size=(400, obs_dim)),
        data.normal(size=(400, obs_dim)),
        data.uniform(-1, 1, (400, act_dim)),
        data.normal(size=400),
        (data.random(400) < 0.1) * 1.0,
    )
    return sac, [sac.critic, sac.actor, sac.critic_target, sac.actor_target]


def pixel_learner(device):
    """ERL-TD(DrQ)'s learner (K = 2 heads on the conv trunk, 84 x 84 x 9 frames) with 300 fixed transitions, at batch
    64 with --encoder-chunk 32: the CPU runs the encoder in two pieces, CUDA the whole batch (the chunk is 0 there)."""
    import numpy as np
    import torch

    import erltd_drq_pixels as pixels

    args = pixels.Args(
        num_q=2, critic_hidden=64, critic_layers=2, actor_hidden=64, batch_size=64, encoder_chunk=32, cuda=False
    )
    data = np.random.default_rng(0)
    stack, act_dim = 3, 1
    build = lambda dev: pixels.EnsembleDrQ(
        (3 * stack, 84, 84),
        act_dim,
        -np.ones(act_dim),
        np.ones(act_dim),
        args,
        pixels.FrameStackReplayBuffer(400, (3, 84, 84), stack, act_dim, args.sigma_history_len, dev, 100),
        dev,
    )
    torch.manual_seed(0)
    reference = build(torch.device("cpu"))
    drq = build(torch.device(device))
    for name in ("actor", "critic", "critic_target"):
        getattr(drq, name).load_state_dict(getattr(reference, name).state_dict())
    frames = data.integers(0, 256, (301, 3, 84, 84), dtype=np.uint8)
    for t in range(300):
        first = t % 100 == 0
        history = [frames[max(t - k, t - t % 100)] for k in (2, 1, 0)]
        obs = np.concatenate(history)[None]
        next_obs = np.concatenate(history[1:] + [frames[t + 1]])[None]
        drq.buffer.add(obs, next_obs, data.uniform(-1, 1, (1, act_dim)), data.normal(size=1), np.zeros(1), [first], [0])
    return drq, [drq.critic, drq.actor, drq.critic_target]


def compare_update(part: str, device: str) -> dict:
    """Two updates (the first with the actor/temperature step) on CPU and on `device` from the same weights and
    batch; the largest differences of the update statistics and of every weight, and whether they pass."""
    import numpy as np
    import torch

    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    make = state_learner if part == "state" else pixel_learner
    results, pieces = [], {}
    for where, dev in (("cpu", "cpu"), ("device", device)):
        learner, modules = make(dev)
        if part == "pixels":  # the batch sizes the conv trunk sees: pieces of --encoder-chunk on CPU, whole on CUDA
            seen = pieces.setdefault(where, set())
            learner.critic.encoder.convs.register_forward_pre_hook(lambda module, inputs, seen=seen: seen.add(len(inputs[0])))
        with RandomOnCPU():
            torch.manual_seed(1)
            for _ in range(2):
                learner.update(learner.args.batch_size)
        script = importlib.import_module("erltd_continuous" if part == "state" else "erltd_drq_pixels")
        stats = script.take_update_stats(learner)
        weights = [p.detach().cpu().double() for m in modules for p in m.state_dict().values()]
        results.append(
            (stats, weights + [learner.log_alpha.detach().cpu().double().reshape(1)], learner.buffer.sigma_history.cpu())
        )
    (stats_a, weights_a, sigma_a), (stats_b, weights_b, sigma_b) = results
    worst_stat = max(abs(stats_a[k] - stats_b[k]) / (TOLERANCE["atol"] + TOLERANCE["rtol"] * abs(stats_a[k])) for k in stats_a)
    worst_weight = max(
        float(((a - b).abs() / (TOLERANCE["atol"] + TOLERANCE["rtol"] * a.abs())).max()) for a, b in zip(weights_a, weights_b)
    )
    return {
        "part": part,
        "devices": ["cpu", device],
        "stats_cpu": stats_a,
        "stats_device": stats_b,
        "max_weight_abs_diff": max(float((a - b).abs().max()) for a, b in zip(weights_a, weights_b)),
        "sigma_history_abs_diff": float((sigma_a - sigma_b).abs().max()),
        "worst_over_tolerance": max(worst_stat, worst_weight),
        "tolerance": TOLERANCE,
        "passed": bool(max(worst_stat, worst_weight) <= 1.0 and np.isfinite(worst_weight)),
        **({"encoder_batches": {where: sorted(sizes) for where, sizes in pieces.items()}} if pieces else {}),
    }


# ---------------------------------------------------------------- the runs
SIZE = ["--critic-hidden", "256", "--critic-layers", "2"]
TINY_STATE = [
    "--env-id",
    "Hopper-v4",
    "--total-timesteps",
    "2000",
    "--learning-starts",
    "500",
    "--eval-freq",
    "1000",
    "--eval-episodes",
    "1",
    "--bias-eval-freq",
    "0",
    "--print-freq",
    "0",
    "--checkpoint-freq",
    "0",
    "--batch-size",
    "64",
    *SIZE,
]
TINY_PIXELS = [
    "--env-id",
    "cartpole-swingup",
    "--total-timesteps",
    "2000",
    "--learning-starts",
    "800",
    "--eval-freq",
    "1000",
    "--eval-episodes",
    "1",
    "--bias-eval-freq",
    "0",
    "--print-freq",
    "0",
    "--checkpoint-freq",
    "0",
    "--batch-size",
    "64",
]


def speed_rows() -> dict:
    """name -> the state script's flags of one speed.py row."""
    import run

    sac_cleanrl = list(run.VARIANTS["sac-cleanrl"])
    rows = {}
    for mode, extra in (("eager", []), ("compile", ["--compile"])):
        rows[f"ERL-TD 256x2, {mode}"] = SIZE + extra
        rows[f"SAC mode 256x2, {mode}"] = SIZE + ["--pop-size", "0", "--num-q", "2", "--backup", "min"] + extra
        rows[f"ERL-TD authors' defaults (K=4, 3x512), {mode}"] = extra
    rows["SAC mode on CleanRL's settings (sac-cleanrl) 256x2, eager"] = SIZE + sac_cleanrl
    return rows


def pixel_rows() -> dict:
    import speed

    return {name: flags for name, flags in speed.PIXEL_CONFIGS.items()}


def learning_run_flags(frames: int) -> list:
    """ERL-TD(DrQ) on cartpole-swingup at the script's defaults (the paper's batch 512), five evaluations."""
    return [
        "--env-id",
        "cartpole-swingup",
        "--total-timesteps",
        str(frames),
        "--eval-freq",
        str(max(frames // 5, 1)),
        "--bias-eval-freq",
        "0",
        "--checkpoint-freq",
        "0",
        "--print-freq",
        str(max(frames // 10, 1)),
    ]


def check_parses(script: str, flags: list) -> None:
    """The script's own parsing and argument checks (tyro, validate_args), as its main would run them."""
    import tyro

    module = importlib.import_module(script[:-3])
    module.validate_args(tyro.cli(module.Args, args=flags))


RUNS = os.path.join(ROOT, "benchmark", "out", "gpu-runs")  # TensorBoard runs: not in --out (8 files come back)


def run_script(script: str, flags: list, log: str, cuda: bool, timeout: float) -> dict:
    """Run a script to its end; its summary (the NaN guard exits non-zero on non-finite losses), exit code, log."""
    cmd = [
        sys.executable,
        "-W",
        "ignore",
        os.path.join(ROOT, script),
        *flags,
        "--cuda" if cuda else "--no-cuda",
        "--log-dir",
        RUNS,
    ]
    started = time.time()
    with open(log, "w") as f:
        try:
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            rc = "timeout"
    summary = None
    with open(log) as f:
        for line in f:
            if line.startswith("summary "):
                summary = json.loads(line[len("summary ") :])
    ok = rc == 0 and summary is not None and all(math.isfinite(v) for v in summary.values() if isinstance(v, float))
    return {"command": " ".join(cmd[2:]), "exit": rc, "seconds": round(time.time() - started, 1), "ok": ok, "summary": summary}


def versions() -> dict:
    import torch

    out = {
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none",
    }
    for name in sorted({normalised(w.split("==")[0]) for w in WHEELS["pixels"]} | {"numpy", "tensorboard"}):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[name] = importlib.metadata.version(name)
    return out


def markdown(report: dict) -> str:
    lines = [f"# gpu_check {report['part']} ({report['date']})", "", "| | |", "|-|-|"]
    lines += [f"| {k} | {v} |" for k, v in report["versions"].items()]
    c = report["correctness"]
    lines += [
        "",
        f"correctness, CPU against {c['devices'][1]}: {'passed' if c['passed'] else 'FAILED'} "
        f"(largest weight difference {c['max_weight_abs_diff']:.2e}; worst/tolerance "
        f"{c['worst_over_tolerance']:.3f}, tolerance rtol {TOLERANCE['rtol']} atol {TOLERANCE['atol']})",
        "",
    ]
    if "correctness_pixels" in report:
        c = report["correctness_pixels"]
        lines += [
            f"correctness (pixels), CPU against {c['devices'][1]}: {'passed' if c['passed'] else 'FAILED'} "
            f"(largest weight difference {c['max_weight_abs_diff']:.2e}; the encoder's batches: "
            f"{c['encoder_batches']['cpu']} on CPU, {c['encoder_batches']['device']} on {c['devices'][1]})",
            "",
        ]
    if "missing_wheels" in report:
        lines += [
            f"commands parsed: {report['commands_parsed']}; packages missing from WHEELS: {report['missing_wheels']}",
            "",
        ]
    for name, r in report.get("runs", {}).items():
        lines.append(f"- {name}: {'ok' if r['ok'] else 'FAILED'} (exit {r['exit']}, {r['seconds']} s)")
    if report.get("speed"):
        lines += ["", "| configuration | learning frames/s | s per 10,000 frames |", "|-|-|-|"]
        for name, sps in report["speed"].items():
            lines.append(f"| {name} | {sps:.1f} | {10_000 / sps:.1f} |" if sps else f"| {name} | failed | |")
        lines.append(f"\nThe paper's Table 2 (ERL-TD, Hopper, RTX 3090): {TABLE_2_SECONDS} s per 10,000 frames.")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=["state", "pixels"], default="state")
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmark", "out", "gpu"))
    parser.add_argument("--dry-run", action="store_true", help="no GPU: check the plan, correctness CPU vs CPU")
    parser.add_argument("--download", action="store_true", help="download the wheels into --wheels and stop")
    parser.add_argument("--wheels", default=os.path.join(ROOT, ".whl"))
    parser.add_argument("--list-wheels", choices=list(WHEELS), help="print the wheel files of a part and stop")
    parser.add_argument("--budget-s", type=float, default=300.0, help="seconds this part may take in all")
    parser.add_argument("--window", type=int, default=2000, help="learning frames of each state speed run")
    parser.add_argument("--pixel-window", type=int, default=1600, help="learning frames of each pixel speed run")
    args = parser.parse_args(argv)
    if args.list_wheels:
        print(" ".join(wheels_for(args.list_wheels, args.wheels)))
        return 0
    if args.download:
        download(args.wheels)
        return 0
    os.makedirs(args.out, exist_ok=True)
    started = time.time()
    report = {
        "part": "dry-run" if args.dry_run else args.part,
        "date": datetime.date.today().isoformat(),
        "versions": versions(),
    }
    if args.dry_run:
        report["missing_wheels"] = {part: missing_wheels(part) for part in WHEELS}
        commands = [
            ("erltd_continuous.py", TINY_STATE),
            ("erltd_continuous.py", TINY_STATE + ["--compile"]),
            ("erltd_drq_pixels.py", TINY_PIXELS),
            ("erltd_drq_pixels.py", learning_run_flags(20_000)),
        ]
        commands += [("erltd_continuous.py", flags) for flags in speed_rows().values()]
        commands += [("erltd_drq_pixels.py", flags + ["--batch-size", "512"]) for flags in pixel_rows().values()]
        for script, flags in commands:
            check_parses(script, flags)
        report["commands_parsed"] = len(commands)
        report["correctness"] = compare_update("state", "cpu")
        report["correctness_pixels"] = compare_update("pixels", "cpu")
        ok = (
            not any(report["missing_wheels"].values())
            and report["correctness"]["passed"]
            and report["correctness_pixels"]["passed"]
        )
    else:
        import torch

        if not torch.cuda.is_available():
            parser.error("no CUDA device here: run --dry-run on a CPU machine")
        report["correctness"] = compare_update(args.part, "cuda")
        runs, speed = {}, {}
        import speed as speed_py

        if args.part == "state":
            for mode, extra in (("eager", []), ("compile", ["--compile"])):
                runs[f"tiny run, {mode}"] = run_script(
                    "erltd_continuous.py", TINY_STATE + extra, os.path.join(args.out, f"tiny_{mode}.log"), True, 240
                )
            for name, flags in speed_rows().items():
                if time.time() - started > args.budget_s - 30:
                    speed[name], report.setdefault("speed_errors", {})[name] = None, "skipped: over --budget-s"
                    continue
                try:
                    speed[name] = speed_py.run_ours(flags, "Hopper-v4", 2000, args.window, 1, cuda=True)
                except RuntimeError as error:
                    speed[name], report.setdefault("speed_errors", {})[name] = None, str(error)[-400:]
        else:
            runs["tiny run, eager"] = run_script(
                "erltd_drq_pixels.py", TINY_PIXELS, os.path.join(args.out, "tiny_eager.log"), True, 240
            )
            for name, flags in pixel_rows().items():
                try:
                    speed[name] = speed_py.run_pixels(flags, "cartpole-swingup", 512, args.pixel_window, 1)
                except subprocess.CalledProcessError as error:
                    speed[name], report.setdefault("speed_errors", {})[name] = None, str(error.stderr)[-400:]
            left = args.budget_s - (time.time() - started) - 60  # a minute for startup, evaluations and the report
            sps = speed.get("(p1) ERL-TD(DrQ)")
            if sps and left > 60:
                frames = int(8000 + sps * (left - 40))  # 1000 random agent steps x action repeat 8 come first
                runs["learning run"] = run_script(
                    "erltd_drq_pixels.py", learning_run_flags(frames), os.path.join(args.out, "learning.log"), True, left + 30
                )
        report["runs"], report["speed"] = runs, speed
        ok = report["correctness"]["passed"] and all(r["ok"] for r in runs.values()) and all(speed.values())
    report["seconds"] = round(time.time() - started, 1)
    name = f"gpu_check_{report['part']}"
    with open(os.path.join(args.out, name + ".json"), "w") as f:
        json.dump(report, f, indent=1, default=str)
    with open(os.path.join(args.out, name + ".md"), "w") as f:
        f.write(markdown(report))
    print(markdown(report))
    if args.dry_run and any(report["missing_wheels"].values()):
        print(f"missing from WHEELS: {report['missing_wheels']}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
