"""The provenance of a reference run (CleanRL's, the authors' ERL-TD or DrQ's code), printed as one JSON object.

    /path/to/their/venv/bin/python benchmark/provenance.py --code-dir ~/src/drq --threads 1

Run with the reference's own python (benchmark/run.py does, into each reference job's `provenance.json`), so that
the versions are those its code ran on: the reference's commit, whether its checkout differs from that commit and
a digest of the difference (`git diff HEAD` and the untracked files' names), this project's commit, the versions
that decide the numbers, a digest of every installed package (`pip freeze`'s name==version lines, sorted), the CPU
and the thread count. Our two scripts write the same fields for their own runs (their `provenance()`); only the
standard library is used here, since a reference's venv need not have what ours has.
"""

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from importlib import metadata

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VERSIONED = ("torch", "mujoco", "gymnasium", "dm_control", "numpy", "kornia")  # kornia: DrQ's code shifts with it


def git(folder, *words):
    """git's output in `folder`, or None outside a checkout."""
    try:
        return subprocess.run(["git", "-C", folder, *words], capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None


def installed():
    """One pass over the installed packages: {normalised name: version} (the first on the path, as for import) and
    the digest of `pip freeze`'s sorted name==version lines."""
    distributions = list(metadata.distributions())
    frozen = sorted({f"{d.metadata['Name']}=={d.version}" for d in distributions}, key=str.lower)
    versions = {d.metadata["Name"].lower().replace("_", "-"): d.version for d in reversed(distributions)}
    return versions, hashlib.sha256("\n".join(frozen).encode()).hexdigest()


def cpu_model():
    if os.path.isfile("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    return platform.processor() or None


def reference_provenance(code_dir, threads=None):
    """The record of one reference run whose code is the checkout `code_dir`."""
    versions, packages_sha256 = installed()
    commit, code_commit = git(ROOT, "rev-parse", "HEAD"), git(code_dir, "rev-parse", "HEAD")
    difference = None
    if code_commit is not None:
        untracked = git(code_dir, "ls-files", "--others", "--exclude-standard") or ""
        difference = (git(code_dir, "diff", "HEAD") or "") + untracked
    return {
        "commit": commit and commit.strip(),
        "dirty": None if commit is None else bool(git(ROOT, "status", "--porcelain", "--untracked-files=no")),
        "code_dir": os.path.abspath(code_dir),
        "code_commit": code_commit and code_commit.strip(),
        "code_dirty": None if difference is None else bool(difference),
        "code_diff_sha256": None if not difference else hashlib.sha256(difference.encode()).hexdigest(),
        "python": platform.python_version(),
        **{name: versions.get(name.replace("_", "-")) for name in VERSIONED},
        "packages_sha256": packages_sha256,
        "cpu": cpu_model(),
        "cpus": os.cpu_count(),
        "gpu": None,
        "threads": threads,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--code-dir", required=True, help="the reference's checkout")
    parser.add_argument("--threads", type=int, help="the threads its job was given")
    args = parser.parse_args(argv)
    if not os.path.isdir(args.code_dir):
        parser.error(f"--code-dir {args.code_dir} is not a folder: give the reference's checkout")
    json.dump(reference_provenance(args.code_dir, args.threads), sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
