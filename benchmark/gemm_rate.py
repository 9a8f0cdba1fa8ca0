"""GFLOP/s of one torch thread on the matrix products of a 256-wide hidden layer, at the batch sizes ERL-TD uses
(33: a population frame's dynamic batch early on; 256: an RL frame's): K = 4 critics batched (`baddbmm` forward,
`bmm` for the two gradients, as autograd computes them) against CleanRL's one `addmm` per critic.

    python benchmark/gemm_rate.py [--threads 1] [--repeats 200]
"""

import argparse
import time

import torch


def rate(fn, flops: float, repeats: int) -> str:
    for _ in range(10):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    seconds = (time.perf_counter() - start) / repeats
    return f"{seconds * 1e6:.0f} µs, {flops / seconds / 1e9:.1f} GFLOP/s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"| batch | product | time, rate ({args.threads} thread(s)) |\n|-|-|-|")
    for batch in (33, 256):
        x, grad = torch.randn(4, batch, 256), torch.randn(4, batch, 256)
        w, b = torch.randn(4, 256, 256), torch.randn(4, 1, 256)
        flops = 2 * 4 * batch * 256 * 256
        products = {
            "K = 4: baddbmm(b, x, w)": lambda: torch.baddbmm(b, x, w),
            "K = 4: bmm(grad, w^T) (input gradient)": lambda: torch.bmm(grad, w.transpose(1, 2)),
            "K = 4: bmm(x^T, grad) (weight gradient)": lambda: torch.bmm(x.transpose(1, 2), grad),
            "4 × addmm (CleanRL's critics one by one)": lambda: [torch.addmm(b[0, 0], x[0], w[0]) for _ in range(4)],
        }
        for name, fn in products.items():
            print(f"| {batch} | {name} | {rate(fn, flops, args.repeats)} |")


if __name__ == "__main__":
    main()
