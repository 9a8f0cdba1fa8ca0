"""Run a Python script under torch's FlopCounterMode and print the floating-point operations it performed:

    python benchmark/count_flops.py SCRIPT [ARGS...]

prints, after the script's own output, one line `flops {"total": N, "by_op": {...}, "ops": M}` (JSON).
FlopCounterMode counts the matrix products and convolutions (forward and backward), which are the arithmetic of
these learners; pointwise ops are not counted. `ops` is the number of tensor operations that reached torch's
dispatcher (every op, pointwise and views included): what a learner pays per-op overhead on. benchmark/speed.py
--flops uses it on our scripts and on CleanRL's, over the same window.
"""

import json
import os
import runpy
import sys

from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode


class OpCounter(TorchDispatchMode):
    """Counts every op that reaches the dispatcher and runs it unchanged."""

    def __init__(self):
        super().__init__()
        self.ops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops += 1
        return func(*args, **(kwargs or {}))


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit("usage: python benchmark/count_flops.py SCRIPT [ARGS...]")
    script = os.path.abspath(sys.argv[1])
    sys.argv = [script] + sys.argv[2:]
    sys.path.insert(0, os.path.dirname(script))
    counter, op_counter = FlopCounterMode(display=False), OpCounter()
    with counter, op_counter:
        try:
            runpy.run_path(script, run_name="__main__")
        except SystemExit as stop:
            if stop.code not in (None, 0):
                raise
    by_op = {str(op): int(n) for op, n in counter.get_flop_counts()["Global"].items()}
    print("flops " + json.dumps({"total": int(counter.get_total_flops()), "by_op": by_op, "ops": op_counter.ops}), flush=True)


if __name__ == "__main__":
    main()
