"""What the pixel update's other levers would pay (issue 53), each timed against what erltd_drq_pixels.py does now,
on the script's own encoder and augmentation at each batch size, the two interleaved for --rounds rounds (median):

- one pass for the shifts: the encoder over the two shifts of a batch as one batch of 2B, instead of two batches of
  B (forward without gradient, as for s' and the target; forward and backward, as for the critic's loss);
- channels-last memory format for the encoder's weights and inputs (forward and backward of two shifts);
- the padding once: the uint8 frames converted to float and padded once per batch, instead of once per shift;
- an integer crop: slicing the padded frames at the drawn offsets, instead of grid_sample (not bitwise: grid_sample
  interpolates at float coordinates, so a crop moves pixel values; timed only to bound what it could pay).

    python benchmark/pixel_levers.py --batch-sizes 32 128 --rounds 5 --out benchmark/results/pixel-speed/levers.md

A lever's ratio is the current way's seconds over the lever's (above 1: the lever is faster), for that piece of the
update only; profile_pixels.py gives each piece's share of a whole update.
"""

import argparse
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
os.environ.setdefault("MUJOCO_GL", "egl")

import erltd_drq_pixels as pixels  # noqa: E402


def seconds(fn, repeats: int) -> float:
    fn()  # warm
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def integer_crop(images: torch.Tensor, pad: int = 4) -> torch.Tensor:
    """The shift as slices of the padded frames at per-sample integer offsets (the lever timed, not the script's)."""
    n, _, h, w = images.shape
    padded = F.pad(images.float(), (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (n, 2))
    return torch.stack([padded[i, :, y : y + h, x : x + w] for i, (x, y) in enumerate(offsets.tolist())])


def levers(batch_size: int, image_size: int, frame_stack: int, chunk: int):
    """(name, the current way, the lever) for one batch size, on a fresh DrQ encoder (in pieces of `chunk`, as
    --encoder-chunk: one pass of 2B at B = 128 is two pieces, the same work as now) and random frames."""
    encoder = pixels.Encoder(3 * frame_stack, image_size)
    encoder.forward = pixels.in_chunks(encoder.forward, chunk)  # as the script's learner on a CPU
    obs = torch.randint(0, 256, (batch_size, 3 * frame_stack, image_size, image_size), dtype=torch.uint8)
    shifted = [pixels.random_shift(obs) for _ in range(2)]
    both = torch.cat(shifted)

    def no_grad(batches):
        with torch.no_grad():
            for batch in batches:
                encoder(batch)

    def with_grad(batches):
        encoder.zero_grad(set_to_none=True)
        sum(encoder(batch).sum() for batch in batches).backward()

    pad = 4
    eps = 1.0 / (image_size + 2 * pad)
    arange = torch.linspace(-1.0 + eps, 1.0 - eps, image_size + 2 * pad)[:image_size]
    base = torch.stack(torch.meshgrid(arange, arange, indexing="xy"), -1)

    def padded_once():
        padded = F.pad(obs.float(), (pad, pad, pad, pad), mode="replicate")
        for _ in range(2):
            shift = torch.randint(0, 2 * pad + 1, (batch_size, 1, 1, 2)).float() * 2.0 / (image_size + 2 * pad)
            F.grid_sample(padded, base.unsqueeze(0) + shift, padding_mode="zeros", align_corners=False)

    channels_last = pixels.Encoder(3 * frame_stack, image_size).to(memory_format=torch.channels_last)
    channels_last.load_state_dict(encoder.state_dict())
    channels_last.forward = pixels.in_chunks(channels_last.forward, chunk)
    last = [batch.contiguous(memory_format=torch.channels_last) for batch in shifted]

    def channels_last_grad():
        channels_last.zero_grad(set_to_none=True)
        sum(channels_last(batch).sum() for batch in last).backward()

    return [
        ("channels-last encoder (weights and inputs), forward and backward", lambda: with_grad(shifted), channels_last_grad),
        ("one pass for the two shifts, encoder without gradient", lambda: no_grad(shifted), lambda: no_grad([both])),
        ("one pass for the two shifts, encoder forward and backward", lambda: with_grad(shifted), lambda: with_grad([both])),
        ("the padding once for two shifts", lambda: [pixels.random_shift(obs) for _ in range(2)], padded_once),
        (
            "an integer crop (not bitwise) for two shifts",
            lambda: [pixels.random_shift(obs) for _ in range(2)],
            lambda: [integer_crop(obs) for _ in range(2)],
        ),
    ]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 128])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3, help="calls timed per round and way")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument("--frame-stack", type=int, default=3)
    parser.add_argument("--encoder-chunk", type=int, default=pixels.Args.encoder_chunk)
    parser.add_argument("--out", help="write the table (markdown) here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rows = ["| batch | lever | now, ms | lever, ms | ratio per round | median ratio |", "|-|-|-|-|-|-|"]
    results = {}
    for batch_size in args.batch_sizes:
        for name, now, lever in levers(batch_size, args.image_size, args.frame_stack, args.encoder_chunk):
            times = [(seconds(now, args.repeats), seconds(lever, args.repeats)) for _ in range(args.rounds)]
            ratios = [a / b for a, b in times]
            now_ms = 1e3 * statistics.median(a for a, _ in times)
            lever_ms = 1e3 * statistics.median(b for _, b in times)
            results[(batch_size, name)] = statistics.median(ratios)
            per_round = ", ".join(f"{r:.2f}" for r in ratios)
            rows.append(
                f"| {batch_size} | {name} | {now_ms:.1f} | {lever_ms:.1f} | {per_round} | {statistics.median(ratios):.2f} |"
            )
            print(rows[-1], flush=True)
    table = "\n".join(rows)
    head = f"{' '.join(sys.argv[1:]) or 'defaults'}; {args.threads} torch thread(s), torch {torch.__version__}"
    if args.out:
        with open(args.out, "w") as f:
            f.write(f"benchmark/pixel_levers.py {head}\n\n{table}\n")
    return results


if __name__ == "__main__":
    main()
