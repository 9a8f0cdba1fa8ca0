"""Turn TensorBoard runs into the paper's figures and tables.

    python benchmark/report.py benchmark/out/grid --frames 10000 20000 30000

Finds every TensorBoard run below the given folders (any depth; a run's name is the scripts'
`<env>__<variant>__<seed>__<time>`, the variant being the `--exp-name` that benchmark/run.py sets) and writes to
`--out` (default: the first folder):
  curves.png   learning curves, one panel per env, mean and +/- std shading over seeds per variant, x in frames
               (paper Fig. 6 style);
  table.md     mean +/- std of `--tag` (eval/return) at the chosen frame counts per env and variant (paper
               Table 1 style), then frames/s per variant (the runs' last `charts/SPS`; with --learning-from F,
               also frames/s from frame F on, from the event times of the `--tag` points at or past F); with
               --per-seed, each seed's values and frames/s too;
  aggregate.md the field's statistics (rliable: Agarwal et al. 2021) at each frame count: per env and variant the
               interquartile mean (IQM) over seeds with a 95% stratified-bootstrap confidence interval; over envs,
               the IQM of scores normalised per env by the `--reference` variant's mean there, and the probability
               that a run of each variant beats a run of the reference (averaged over envs), each with its CI;
  aggregate.png those aggregate IQMs and CIs per frame count, each variant labelled with the number of envs its
               aggregate covers (needs `pip install rliable`; skipped without it);
  updates.md   with --updates, each variant's update count (done.json) and mean batch size as its runs logged them:
               each generation's frames paid for at the dynamic batch its next boundary logged, the rest at
               --batch-size.
Runs without events, without the tag, or too short for a frame count are listed as skipped, with the reason. A job
folder of benchmark/run.py whose TensorBoard run is missing falls back to the evaluation history of its done.json
(eval/return, eval/rl_return and eval/elite_return only; no frames/s); where both are there, an evaluation in
done.json that the TensorBoard run lacks is put back and named under the table (a resume before be40596 purged
the scalars logged at its checkpoint's frame).
A seed's value at a frame count is its curve linearly interpolated there (evaluations land on the first frame at or
past each multiple of --eval-freq, a few frames late when the population steps together).
--published CSV (columns env,label,frames,mean,std,seeds,source; benchmark/drq_published.py writes one) adds
published curves that were not run here: a dashed line each on its env's panel, and a table of their means at the
chosen frame counts (interpolated inside their frames only), with their sources.
"""

import argparse
import json
import os
import re
import sys
from collections import defaultdict

import numpy as np


def parse_run_name(name):
    """(env, variant, seed) of `<env>__<variant>__<seed>__<time>`, or None."""
    parts = name.split("__")
    if len(parts) < 3 or not parts[2].lstrip("-").isdigit():
        return None
    return parts[0], parts[1], int(parts[2])


def find_runs(folders):
    """Every folder holding a TensorBoard event file, with (env, variant, seed) parsed from its name, and every job
    folder whose done.json has no event file below it (its evaluation history stands in)."""
    runs, skipped = [], []
    for root in folders:
        for folder, _, names in os.walk(root):
            if not any(n.startswith("events.out.tfevents") for n in names):
                has_events_below = any(n.startswith("events.out.tfevents") for _, _, ns in os.walk(folder) for n in ns)
                if not has_events_below and "done.json" in names:
                    with open(os.path.join(folder, "done.json")) as f:
                        summary = json.load(f)
                    parsed = parse_run_name(summary.get("run_name", ""))
                    if parsed and summary.get("eval_history"):
                        env, variant, seed = parsed
                        runs.append(
                            {
                                "path": folder,
                                "env": env,
                                "variant": variant,
                                "seed": seed,
                                "eval_history": summary["eval_history"],
                            }
                        )
                        continue
                if not has_events_below and (len(os.path.basename(folder).split("__")) >= 4 or "log.txt" in names):
                    skipped.append((folder, "no event file" + (" (see its log.txt)" if "log.txt" in names else "")))
                continue
            if f"{os.sep}drq_workspace{os.sep}" in f"{folder}{os.sep}":
                continue  # DrQ's own TensorBoard log (drq_compat.py writes the run that is read)
            parsed = parse_run_name(os.path.basename(folder))
            if parsed is None:
                skipped.append((folder, "name is not <env>__<variant>__<seed>__<time>"))
                continue
            runs.append({"path": folder, "env": parsed[0], "variant": parsed[1], "seed": parsed[2]})
    return runs, skipped


HISTORY_KEYS = {"eval/return": "return", "eval/rl_return": "rl_return", "eval/elite_return": "elite_return"}


def history_scalars(history, tags):
    """The scalars of a done.json evaluation history, as load_scalars gives them."""
    out = {}
    for tag in tags:
        points = [(r["frames"], r[HISTORY_KEYS[tag]]) for r in history if HISTORY_KEYS.get(tag, "") in r]
        if points:
            out[tag] = (
                np.array([p[0] for p in points], dtype=float),
                np.array([p[1] for p in points], dtype=float),
                None,
            )  # no wall times
    return out


def load_scalars(path, tags):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(path, size_guidance={"scalars": 0})
    events.Reload()
    available = set(events.Tags().get("scalars", []))
    return {
        tag: tuple(
            np.array([getattr(e, field) for e in events.Scalars(tag)], dtype=float) for field in ("step", "value", "wall_time")
        )
        for tag in tags
        if tag in available
    }


def job_summary(run):
    """The final summary (done.json) of the benchmark/run.py job that holds a TensorBoard run (<job>/runs/<run>), or
    None."""
    done = os.path.join(os.path.dirname(os.path.dirname(run["path"])), "done.json")
    if not os.path.isfile(done):
        return None
    with open(done) as f:
        return json.load(f)


def restore_from_done(run, scalars, tag):
    """Evaluations that a job's done.json (<job>/runs/<run>: the run's own summary) holds and its TensorBoard run
    lacks are put back, and the run notes how many: a resume before 2026-12-17 (be40596) purged the scalars logged at
    its checkpoint's frame, evaluations included."""
    summary = job_summary(run)
    if tag not in scalars or tag not in HISTORY_KEYS or summary is None:
        return
    history = summary.get("eval_history") or []
    steps, values, wall_times = scalars[tag]
    missing = [
        (r["frames"], r[HISTORY_KEYS[tag]])
        for r in history
        if HISTORY_KEYS[tag] in r and r["frames"] not in set(steps.tolist())
    ]
    if missing:
        scalars[tag] = (
            np.concatenate([steps, [m[0] for m in missing]]),
            np.concatenate([values, [m[1] for m in missing]]),
            None if wall_times is None else np.concatenate([wall_times, [np.nan] * len(missing)]),
        )
        run["restored"] = [m[0] for m in missing]


def collect(folders, tag, frames, window=0, beside=()):
    """Load the runs, and those below each (folder, label) of `beside` as variants named `<variant> <label>`; returns
    ({(env, variant): [run, ...]}, skipped [(path, reason)])."""
    runs, skipped = find_runs(folders)
    for folder, label in beside:
        more, more_skipped = find_runs([folder])
        runs += [{**run, "variant": f"{run['variant']} {label}"} for run in more]
        skipped += more_skipped
    groups = defaultdict(list)
    for run in runs:
        scalars = (
            history_scalars(run["eval_history"], [tag])
            if "eval_history" in run
            else load_scalars(run["path"], [tag, "charts/SPS"])
        )
        if "eval_history" not in run:
            restore_from_done(run, scalars, tag)
        if tag not in scalars:
            skipped.append((run["path"], f"no {tag} scalars"))
            continue
        steps, values, wall_times = scalars[tag]
        order = np.argsort(steps, kind="stable")
        run["steps"], run["values"] = steps[order], values[order]
        run["wall_times"] = None if wall_times is None else wall_times[order]
        if len(run["steps"]) < 2:
            skipped.append((run["path"], f"too short: {len(run['steps'])} {tag} point(s)"))
            continue
        if "charts/SPS" in scalars:
            run["sps"] = float(scalars["charts/SPS"][1][-1])
        groups[(run["env"], run["variant"])].append(run)
    for (env, variant), members in groups.items():
        for f in frames:
            for run in members:
                if value_at(run, f, window) is None:
                    skipped.append((run["path"], f"too short for {f} frames (last {tag} at {int(run['steps'][-1])})"))
    return groups, skipped


def read_provenance(path):
    """The provenance records of a run: its folder's provenance.json (our scripts: one record per process, start and
    resumes) or its job folder's (a reference's, two levels up: <job>/runs/<run>); [] where none was written."""
    for folder in (path, os.path.dirname(os.path.dirname(path))):
        candidate = os.path.join(folder, "provenance.json")
        if os.path.isfile(candidate):
            with open(candidate) as f:
                records = json.load(f)
            return records if isinstance(records, list) else [records]
    return []


def provenance_warnings(groups):
    """One line per code (one of our scripts, or a reference's checkout) whose runs in this table mix versions of
    the algorithm (our script's digest; a reference's commit and local changes), of the installed packages (the
    digest of pip freeze) or processors (the CPU model, or the GPU's where one ran), naming which runs have which;
    and one where some runs record no provenance."""
    by_code, unrecorded, recorded = defaultdict(lambda: defaultdict(lambda: defaultdict(list))), [], 0
    for (env, variant), members in sorted(groups.items()):
        for run in sorted(members, key=lambda r: r["seed"]):
            label = f"{env} {variant} seed {run['seed']}"
            records = read_provenance(run["path"])
            if not records:
                unrecorded.append(label)
            recorded += bool(records)
            for record in records:
                # a reference is its variant's code, named by its commit whatever the checkout's path (drq-authors
                # seed 3 ran from another path of the same commit)
                code = record.get("script") or f"{variant} (their code)"
                algorithm = (
                    (record.get("script_sha256") or "")[:12]
                    or (
                        f"{str(record.get('code_commit'))[:12]}"  # a reference: its commit, + a digest of local changes
                        f"{'+' + record['code_diff_sha256'][:8] if record.get('code_diff_sha256') else ''}"
                    )
                )
                by_code[code]["algorithm"][algorithm].append(label)
                by_code[code]["packages"][str(record.get("packages_sha256"))[:12]].append(label)
                by_code[code]["cpu"][str(record.get("gpu") or record.get("cpu"))].append(label)
    lines = []
    kinds_named = (
        ("algorithm", "versions of the algorithm"),
        ("packages", "installed packages (pip freeze)"),
        ("cpu", "processors (CPU or GPU model: frames/s are not comparable, numbers may differ in rounding)"),
    )
    for code, kinds in sorted(by_code.items()):
        for kind, what in kinds_named:
            if len(kinds[kind]) > 1:
                lines.append(
                    f"mixed provenance: {code} runs mix {what}: "
                    + "; ".join(
                        f"{digest}: {', '.join(sorted(set(labels)))}" for digest, labels in sorted(kinds[kind].items())
                    )
                )
    if recorded and unrecorded:
        lines.append(f"mixed provenance: no provenance.json for {', '.join(unrecorded)}")
    return lines


def value_at(run, frame, window=0):
    """A seed's value at `frame`: its curve interpolated there, or with `window` > 0 the mean of its points in
    (frame - window, frame] (training episode returns, one point per episode, are too noisy to read one by one)."""
    if (run["steps"][-1] <= frame - window) if window > 0 else (run["steps"][-1] < frame):
        return None
    if window > 0:
        inside = (run["steps"] > frame - window) & (run["steps"] <= frame)
        if inside.any():
            return float(run["values"][inside].mean())
    return float(np.interp(frame, run["steps"], run["values"]))


def score_table(groups, frames, tag, window=0, digits=1):
    lines = ["| env | variant | seeds | " + " | ".join(f"{f:,} frames" for f in frames) + " |", "|-|-|-|" + "-|" * len(frames)]
    for (env, variant), members in sorted(groups.items()):
        cells = []
        for f in frames:
            values = [v for v in (value_at(run, f, window) for run in members) if v is not None]
            cells.append(f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f} (n={len(values)})" if values else "—")
        lines.append(f"| {env} | {variant} | {len(members)} | " + " | ".join(cells) + " |")
    how = f", each seed's mean over the {window:,} frames up to each column" if window else ""
    return [f"Mean ± std over seeds of `{tag}` (population std, n seeds{how})", ""] + lines


def rate_from(run, frame):
    """Frames per second of wall time from the run's first point at or past `frame` to its last (the points' event
    times: each code's own evaluations included), or None (no wall times, or fewer than two points there)."""
    if run.get("wall_times") is None:
        return None
    past = (run["steps"] >= frame) & np.isfinite(run["wall_times"])  # a point restored from done.json has no time
    steps, walls = run["steps"][past], run["wall_times"][past]
    if len(steps) < 2 or walls[-1] <= walls[0]:
        return None
    return float((steps[-1] - steps[0]) / (walls[-1] - walls[0]))


def speed_table(groups, learning_from=None):
    """frames/s per variant: the runs' last charts/SPS (whole run) and, with `learning_from`, the rate_from it on."""
    extra = [] if learning_from is None else [f"frames/s from {learning_from:,} frames on (event times)"]
    lines = [
        "| env | variant | " + " | ".join(["frames/s (mean ± std over seeds, whole run)"] + extra) + " |",
        "|-|-|-|" + "-|" * len(extra),
    ]
    cell = lambda v: f"{np.mean(v):.1f} ± {np.std(v):.1f}" if v else "—"
    for (env, variant), members in sorted(groups.items()):
        cells = [cell([run["sps"] for run in members if "sps" in run])]
        if learning_from is not None:
            cells.append(cell([r for r in (rate_from(run, learning_from) for run in members) if r is not None]))
        lines.append(f"| {env} | {variant} | " + " | ".join(cells) + " |")
    return lines


def seed_table(groups, frames, tag, window=0, digits=1, learning_from=None):
    """--per-seed: each seed's value at each frame count and its frames/s (two seeds are read one by one)."""
    extra = [] if learning_from is None else [f"frames/s from {learning_from:,} on"]
    lines = [
        f"Each seed's `{tag}`",
        "",
        "| env | variant | seed | " + " | ".join([f"{f:,} frames" for f in frames] + ["frames/s (whole run)"] + extra) + " |",
        "|-|-|-|" + "-|" * (len(frames) + 1 + len(extra)),
    ]
    number = lambda v, d: "—" if v is None else f"{v:.{d}f}"
    for (env, variant), members in sorted(groups.items()):
        for run in sorted(members, key=lambda r: r["seed"]):
            cells = [number(value_at(run, f, window), digits) for f in frames] + [number(run.get("sps"), 1)]
            if learning_from is not None:
                cells.append(number(rate_from(run, learning_from), 1))
            lines.append(f"| {env} | {variant} | {run['seed']} | " + " | ".join(cells) + " |")
    return lines


def hyperparameter(path, name):
    """A flag's value as the run logged it (its TensorBoard `hyperparameters` text), or None."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(path, size_guidance={"tensors": 0})
    events.Reload()
    for tag in events.Tags().get("tensors", []):
        if tag.startswith("hyperparameters"):
            for event in events.Tensors(tag):
                found = re.search(rf"\|{name}\|([^|]*)\|", event.tensor_proto.string_val[0].decode())
                if found:
                    return found.group(1)
    return None


def batch_sizes(run):
    """(updates, mean batch size) of a run, from what it logged: its done.json's `updates` and `population_frames`;
    each generation's frames (its `ea/generation` step less the generation boundary before it) paid for at the batch
    its next boundary logged (`charts/dynamic_batch_size`), every other update at `--batch-size`. None where a log
    lacks one of them or the generations' frames do not add up to the summary's."""
    summary = None if "eval_history" in run else job_summary(run)
    if summary is None or not summary.get("updates"):
        return None
    batch = hyperparameter(run["path"], "batch_size")
    if batch is None:
        return None
    updates, paid = summary["updates"], 0.0
    if summary.get("population_frames"):
        scalars = load_scalars(run["path"], ["ea/generation", "charts/dynamic_batch_size", "charts/SPS"])
        if "ea/generation" not in scalars or "charts/dynamic_batch_size" not in scalars:
            return None
        generations = np.unique(scalars["ea/generation"][0])  # a resume logs its checkpoint's boundary again
        batch_steps, batch_values = scalars["charts/dynamic_batch_size"][:2]
        rate_steps = scalars["charts/SPS"][0] if "charts/SPS" in scalars else []
        boundaries = np.unique(np.concatenate([batch_steps, rate_steps]))
        frames = 0
        for step in generations:
            before, after = boundaries[boundaries < step], batch_steps >= step
            if not len(before) or not after.any():
                return None
            frames += step - before[-1]
            paid += (step - before[-1]) * batch_values[after][np.argmin(batch_steps[after])]
        if frames != summary["population_frames"] or len(generations) != summary.get("generations"):
            return None
        updates_at_batch = updates - frames
    else:
        updates_at_batch = updates
    return updates, (paid + updates_at_batch * float(batch)) / updates


def updates_table(groups):
    """--updates: each variant's update count and mean batch size, as its runs measured them (batch_sizes)."""
    lines = [
        "Updates and their mean batch size, as each run logged them (done.json's updates; the population's frames at "
        "the dynamic batch its generation boundaries logged, the RL actor's at --batch-size)",
        "",
        "| env | variant | seeds | updates | mean batch size | per seed (updates, mean batch) |",
        "|-|-|-|-|-|-|",
    ]
    cell = lambda values, d: f"{np.mean(values):,.{d}f} ± {np.std(values):,.{d}f}" if values else "—"
    for (env, variant), members in sorted(groups.items()):
        measured = [(run["seed"], batch_sizes(run)) for run in sorted(members, key=lambda r: r["seed"])]
        found = [m for _, m in measured if m is not None]
        seeds = "; ".join(f"{seed}: " + ("—" if m is None else f"{m[0]:,}, {m[1]:.1f}") for seed, m in measured)
        lines.append(
            f"| {env} | {variant} | {len(found)} | {cell([m[0] for m in found], 0)} | {cell([m[1] for m in found], 1)} "
            f"| {seeds} |"
        )
    return lines


def score_matrix(groups, env, variant, frame, window=0):
    """The seeds' values of one env and variant at `frame` (None where a seed is too short)."""
    return [v for v in (value_at(run, frame, window) for run in groups.get((env, variant), [])) if v is not None]


ALPHA = 0.05  # the reading rule's level, two-sided (benchmark/results/README.md)
MIN_SEEDS = 3  # fewer seeds on either side give no verdict


def welch(mine, theirs):
    """Welch's unequal-variance t test of mean(mine) - mean(theirs): (difference, half-width of the 95% interval,
    two-sided p); the half-width is also the smallest difference that would give p < ALPHA at these spreads.
    `theirs` a number: the one-sample t test of mean(mine) against that level. With no spread on either side the
    interval is 0 wide and p is nan (no test)."""
    from scipy import stats

    mine = np.asarray(mine, dtype=float)
    level = np.ndim(theirs) == 0
    theirs = np.asarray([theirs] if level else theirs, dtype=float)
    difference = float(mine.mean() - theirs.mean())
    v_mine = mine.var(ddof=1) / len(mine)
    v_theirs = 0.0 if level else theirs.var(ddof=1) / len(theirs)
    se = float(np.sqrt(v_mine + v_theirs))
    if se == 0.0:
        return difference, 0.0, float("nan")
    if level:
        df = len(mine) - 1
    else:
        df = (v_mine + v_theirs) ** 2 / (v_mine**2 / (len(mine) - 1) + v_theirs**2 / (len(theirs) - 1))
    half_width = float(stats.t.ppf(1 - ALPHA / 2, df) * se)
    return difference, half_width, float(2 * stats.t.sf(abs(difference) / se, df))


def separation(mine, theirs):
    """'above' / 'below' where every seed of `mine` lies beyond every seed of `theirs` (or beyond the level
    `theirs`), else 'no'."""
    theirs = [theirs] if np.ndim(theirs) == 0 else theirs
    if min(mine) > max(theirs):
        return "above"
    if max(mine) < min(theirs):
        return "below"
    return "no"


def verdict(mine, theirs):
    """The rule's verdict on `mine` against `theirs` (seeds, or a level), mechanically: ahead / behind when Welch's
    p < ALPHA and every seed lies beyond every seed on that side, both; the seeds cannot tell otherwise (saying which
    clause fails when only one holds); no verdict with fewer than MIN_SEEDS seeds on either side."""
    if min(len(mine), MIN_SEEDS if np.ndim(theirs) == 0 else len(theirs)) < MIN_SEEDS:
        return f"no verdict (fewer than {MIN_SEEDS} seeds)"
    difference, _, p = welch(mine, theirs)
    beyond = separation(mine, theirs)
    significant = p < ALPHA  # nan (no spread) is never significant
    if significant and beyond == ("above" if difference > 0 else "below"):
        return "ahead" if difference > 0 else "behind"
    if significant:
        return "the seeds cannot tell (p < 0.05, but the seeds overlap)"
    if beyond != "no":
        return f"the seeds cannot tell (every seed {beyond}, but p >= 0.05)"
    return "the seeds cannot tell"


def level_of(name):
    """A --pair THEIRS that is a number (e.g. 0 for a bias): a level to test against, not a variant."""
    try:
        return float(name)
    except ValueError:
        return None


def diff_table(groups, frames, tag, comparisons, window=0, digits=1):
    """diff.md: for each env and (theirs, mine) comparison, at each frame count, the difference of means and the
    rule's computed test (welch, separation, verdict)."""
    number = lambda v: "—" if not np.isfinite(v) else f"{v:+.{digits}f}"
    how = f" (each seed's mean over the {window:,} frames up to the column)" if window else ""
    lines = [
        f"`{tag}`{how}: each comparison's difference of means (mine − theirs) and the reading rule's test "
        f"(benchmark/results/README.md): Welch's 95% t interval and two-sided p, whether every seed lies beyond every "
        f"seed, the smallest difference that would give p < {ALPHA} at these seeds and spreads (the interval's "
        f"half-width), and the verdict that follows",
        "",
        "| env | mine | theirs | frames | seeds | difference | Welch 95% CI | p | every seed beyond | smallest detectable "
        "| verdict |",
        "|-|-|-|-|-|-|-|-|-|-|-|",
    ]
    envs = sorted({env for env, _ in groups})
    for env in envs:
        for theirs, mine in comparisons:
            level = level_of(theirs)
            if (env, mine) not in groups or (level is None and (env, theirs) not in groups):
                continue
            for f in frames:
                a = score_matrix(groups, env, mine, f, window)
                b = score_matrix(groups, env, theirs, f, window) if level is None else level
                if len(a) < 2 or (level is None and len(b) < 2):  # no spread to test: the seeds' count and the verdict
                    answer = verdict(a, b) if a and (level is not None or b) else "—"
                    count = f"{len(a)} v {'level' if level is not None else len(b)}"
                    lines.append(f"| {env} | {mine} | {theirs} | {f:,} | {count} | — | — | — | — | — | {answer} |")
                    continue
                difference, half, p = welch(a, b)
                interval = f"[{number(difference - half)}, {number(difference + half)}]"
                count = f"{len(a)} v {'level' if level is not None else len(b)}"
                lines.append(
                    f"| {env} | {mine} | {theirs} | {f:,} | {count} | {number(difference)} | {interval} | "
                    f"{'—' if not np.isfinite(p) else f'{p:.3f}'} | {separation(a, b)} | {abs(half):.{digits}f} | "
                    f"{verdict(a, b)} |"
                )
    return lines


def aggregate_tables(groups, frames, tag, reference, reps=2000, window=0, digits=1, seed=0):
    """The rliable statistics (module docstring); returns (markdown lines, {frame: {variant: (iqm, low, high)}})."""
    from rliable import library as rly
    from rliable import metrics

    np.random.seed(seed)  # rliable's bootstrap draws from numpy's global state
    envs = sorted({env for env, _ in groups})
    variants = sorted({variant for _, variant in groups})
    iqm = lambda scores: np.array([metrics.aggregate_iqm(scores)])
    lines = [
        f"Interquartile mean (IQM) of `{tag}` over seeds, [95% stratified-bootstrap CI], {reps} bootstrap samples (rliable)",
        "",
        "| env | variant | " + " | ".join(f"{f:,} frames" for f in frames) + " |",
        "|-|-|" + "-|" * len(frames),
    ]
    for env in envs:
        for variant in variants:
            if (env, variant) not in groups:
                continue
            cells = []
            for f in frames:
                values = score_matrix(groups, env, variant, f, window)
                if not values:
                    cells.append("—")
                    continue
                point, ci = rly.get_interval_estimates({"x": np.array(values)[:, None]}, iqm, reps=reps)
                cells.append(
                    f"{point['x'][0]:.{digits}f} [{ci['x'][0, 0]:.{digits}f}, {ci['x'][1, 0]:.{digits}f}] (n={len(values)})"
                )
            lines.append(f"| {env} | {variant} | " + " | ".join(cells) + " |")
    aggregates = {}
    if reference not in variants:
        return lines + ["", f"(no aggregate over envs: the reference variant {reference!r} has no runs)"], aggregates
    lines += [
        "",
        f"Over envs, per variant (only the envs where it and `{reference}` both have runs): IQM of scores "
        f"divided by `{reference}`'s mean score in each env, and P(a run of the variant beats a run of "
        f"`{reference}`) averaged over those envs, each [95% stratified-bootstrap CI]",
        "",
        "| variant | envs | frames | normalised IQM | P(variant > " + reference + ") |",
        "|-|-|-|-|-|",
    ]
    for f in frames:
        aggregates[f] = {}
        for variant in variants:
            shared = [
                env
                for env in envs
                if score_matrix(groups, env, variant, f, window) and score_matrix(groups, env, reference, f, window)
            ]
            if not shared:
                continue
            mine = [score_matrix(groups, env, variant, f, window) for env in shared]
            theirs = [score_matrix(groups, env, reference, f, window) for env in shared]
            n_mine, n_theirs = min(map(len, mine)), min(map(len, theirs))  # runs x envs matrices
            x = np.array([m[:n_mine] for m in mine]).T
            y = np.array([t[:n_theirs] for t in theirs]).T
            scale = np.abs(y.mean(0)) + 1e-8
            point, ci = rly.get_interval_estimates({variant: x / scale}, iqm, reps=reps)
            aggregates[f][variant] = (point[variant][0], ci[variant][0, 0], ci[variant][1, 0], len(shared))
            cell = f"{point[variant][0]:.3f} [{ci[variant][0, 0]:.3f}, {ci[variant][1, 0]:.3f}]"
            if variant == reference:
                improvement = "—"
            else:
                p, p_ci = rly.get_interval_estimates({"p": (x, y)}, metrics.probability_of_improvement, reps=reps)
                low, high = np.ravel(p_ci["p"])[:2]
                improvement = f"{float(np.ravel(p['p'])[0]):.2f} [{low:.2f}, {high:.2f}]"
            lines.append(f"| {variant} | {len(shared)} | {f:,} | {cell} | {improvement} |")
    return lines, aggregates


def plot_aggregates(aggregates, path, reference):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(aggregates), figsize=(4 * len(aggregates), 0.5 * len(next(iter(aggregates.values()))) + 1.5), squeeze=False
    )
    for ax, (frame, by_variant) in zip(axes[0], aggregates.items()):
        names = sorted(by_variant)
        points = np.array([by_variant[n][0] for n in names])
        errors = np.array([[by_variant[n][0] - by_variant[n][1], by_variant[n][2] - by_variant[n][0]] for n in names])
        ax.errorbar(points, range(len(names)), xerr=errors.T, fmt="o", capsize=4)
        # a variant run on fewer envs than another is not comparable with it at a glance: its label says so
        ax.set_yticks(range(len(names)), [f"{n} ({by_variant[n][3]} env{'s' * (by_variant[n][3] > 1)})" for n in names])
        ax.axvline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_title(f"{frame:,} frames")
        ax.set_xlabel(f"IQM of score / {reference}'s mean")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def read_published(paths):
    """{(env, label): {"steps", "values", "std", "seeds", "source"}} from --published CSVs, frames ascending."""
    import csv

    out = defaultdict(list)
    for path in paths:
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                out[(row["env"], row["label"])].append(row)
    return {
        key: {
            "steps": np.array([int(r["frames"]) for r in rows]),
            "values": np.array([float(r["mean"]) for r in rows]),
            "std": np.array([float(r["std"]) for r in rows]),
            "seeds": int(rows[0]["seeds"]),
            "source": rows[0]["source"],
        }
        for key, rows in ((key, sorted(rows, key=lambda r: int(r["frames"]))) for key, rows in out.items())
    }


def published_table(published, frames, digits=1):
    """Their means (± their std) at the frame counts, interpolated between their points, never beyond them."""
    lines = [
        "Published, not run here (mean ± std over their seeds, interpolated between their frames)",
        "",
        "| env | published | seeds | " + " | ".join(f"{f:,} frames" for f in frames) + " |",
        "|-|-|-|" + "-|" * len(frames),
    ]
    for (env, label), ref in sorted(published.items()):
        cells = [
            f"{np.interp(f, ref['steps'], ref['values']):.{digits}f} ± {np.interp(f, ref['steps'], ref['std']):.{digits}f}"
            if ref["steps"][0] <= f <= ref["steps"][-1]
            else "—"
            for f in frames
        ]
        lines.append(f"| {env} | {label} | {ref['seeds']} | " + " | ".join(cells) + " |")
    return (
        lines
        + [""]
        + [
            f"- {label}: {source}"
            for label, source in sorted({(label, ref["source"]) for (_, label), ref in published.items()})
        ]
    )


def plot_curves(groups, path, tag, published=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({env for env, _ in groups})
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.8), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for (e, variant), members in sorted(groups.items()):
            if e != env:
                continue
            # at every frame, the seeds whose runs reach it (a shorter seed drops out instead of cutting the curve)
            grid = np.unique(np.concatenate([run["steps"] for run in members]))
            curves = np.stack(
                [np.where(grid <= run["steps"][-1], np.interp(grid, run["steps"], run["values"]), np.nan) for run in members]
            )
            mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
            ax.plot(grid, mean, label=f"{variant} (n={len(members)} seeds)")
            ax.fill_between(grid, mean - std, mean + std, alpha=0.25)
        for (e, label), ref in sorted((published or {}).items()):
            if e == env:
                ax.plot(ref["steps"], ref["values"], "--o", markersize=3, label=f"{label} (published)")
        ax.set_title(env)
        ax.set_xlabel("frames")
        ax.set_ylabel(tag)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", help="folders to search for TensorBoard runs")
    parser.add_argument("--frames", nargs="+", type=int, default=[100_000, 500_000], help="frame counts of the table")
    parser.add_argument("--tag", default="eval/return")
    parser.add_argument(
        "--window",
        type=int,
        default=0,
        help="average each seed's points over this many frames up to each column (0: interpolate)",
    )
    parser.add_argument("--digits", type=int, default=1, help="decimals in the table (e.g. 3 for losses/alpha)")
    parser.add_argument("--out", help="where curves.png and table.md go (default: the first folder)")
    parser.add_argument("--reference", default="sac", help="the variant that normalises scores in aggregate.md")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap samples of each confidence interval")
    parser.add_argument(
        "--learning-from",
        type=int,
        metavar="FRAME",
        help="add frames/s from FRAME on (e.g. the learning phase), from the --tag points' event times",
    )
    parser.add_argument(
        "--beside",
        nargs=2,
        action="append",
        default=[],
        metavar=("FOLDER", "LABEL"),
        help="more runs, from another grid of the same setting: their variants are named '<variant> LABEL'",
    )
    parser.add_argument(
        "--pair",
        nargs=2,
        action="append",
        default=[],
        metavar=("THEIRS", "MINE"),
        help="diff.md compares MINE against THEIRS (repeat for a chain of links); default: every variant against --reference",
    )
    parser.add_argument(
        "--per-seed", action="store_true", help="add a table of each seed's values and frames/s below the mean +/- std ones"
    )
    parser.add_argument(
        "--updates",
        action="store_true",
        help="write updates.md: each variant's update count and mean batch size, from its runs' logs",
    )
    parser.add_argument(
        "--published",
        action="append",
        default=[],
        metavar="CSV",
        help="published curves to draw and tabulate beside the runs (env,label,frames,mean,std,seeds,source)",
    )
    args = parser.parse_args(argv)
    try:
        published = read_published(args.published)
    except (OSError, KeyError, ValueError) as error:
        parser.error(
            f"--published: {type(error).__name__}: {error} (a CSV with columns env,label,frames,mean,std,seeds,source)"
        )
    out = args.out or args.folders[0]
    groups, skipped = collect(args.folders, args.tag, args.frames, args.window, args.beside)
    for path, reason in skipped:
        print(f"skipped {path}: {reason}")
    if not groups:
        print(f"no usable runs below {', '.join(args.folders)}", file=sys.stderr)
        return 1
    warnings = provenance_warnings(groups)  # printed and written with the table
    restored = [
        f"- {run['path']}: {args.tag} at frame(s) {', '.join(f'{int(f):,}' for f in run['restored'])} from "
        f"its job's done.json (missing from its TensorBoard run: purged by a resume before be40596)"
        for members in groups.values()
        for run in members
        if run.get("restored")
    ]
    warnings += ["Restored evaluations:"] + restored if restored else []
    os.makedirs(out, exist_ok=True)
    plot_curves(groups, os.path.join(out, "curves.png"), args.tag, published)
    per_seed = (
        [""] + seed_table(groups, args.frames, args.tag, args.window, args.digits, args.learning_from) if args.per_seed else []
    )
    text = "\n".join(
        score_table(groups, args.frames, args.tag, args.window, args.digits)
        + ([""] + published_table(published, args.frames, args.digits) if published else [])
        + [""]
        + speed_table(groups, args.learning_from)
        + per_seed
        + ([""] + ["Skipped:"] + [f"- {p}: {r}" for p, r in skipped] if skipped else [])
        + ([""] + warnings if warnings else [])
    )
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    print(f"wrote {os.path.join(out, 'curves.png')} and {os.path.join(out, 'table.md')}")
    if args.updates:
        lines = updates_table(groups)
        with open(os.path.join(out, "updates.md"), "w") as f:
            f.write("\n".join(lines) + "\n")
        print("\n".join(lines))
        print(f"wrote {os.path.join(out, 'updates.md')}")
    variants = sorted({variant for _, variant in groups})
    comparisons = [tuple(pair) for pair in args.pair] or [(args.reference, v) for v in variants if v != args.reference]
    lines = diff_table(groups, args.frames, args.tag, comparisons, args.window, args.digits)
    if len(lines) > 4:  # a comparison whose two variants both have runs
        with open(os.path.join(out, "diff.md"), "w") as f:
            f.write("\n".join(lines) + "\n")
        print("\n".join(lines))
        print(f"wrote {os.path.join(out, 'diff.md')}")
    try:
        import rliable  # noqa: F401
    except ImportError:
        print("aggregate.md skipped: pip install rliable (benchmark/requirements.txt)")
        return 0
    lines, aggregates = aggregate_tables(groups, args.frames, args.tag, args.reference, args.reps, args.window, args.digits)
    with open(os.path.join(out, "aggregate.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    if aggregates and any(aggregates.values()):
        plot_aggregates({f: a for f, a in aggregates.items() if a}, os.path.join(out, "aggregate.png"), args.reference)
    print(f"wrote {os.path.join(out, 'aggregate.md')}" + (" and aggregate.png" if aggregates else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
