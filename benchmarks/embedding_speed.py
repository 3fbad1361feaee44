"""View-embedding throughput per backbone, input size and batch size, plus an accuracy proxy; one run.

Prints crops/s at batch 1 and batch 16 for efficientnet-lite0, -lite2 and -b2 at each input size, the ratio
against the baseline measured in the same run (lite0 at 224 px, batch 1), the end-to-end rate of the default
model including preprocessing from 320x240 frames, and one summary line against the >= 60 crops/s goal.

The accuracy proxy is pair F1 at the best gamma of the ImageNet-only models on synthetic look-alike objects
(same shape and colours, differing stripe period or a small appendage), so "accuracy per millisecond" can be
compared across settings before the simulated scenes exist. It is a proxy, not the acceptance measure.
B2 has no offline ImageNet weights, so its proxy F1 is that of random features and only its speed counts.

Usage: .venv/bin/python benchmarks/embedding_speed.py [--threads 2] [--seconds 2] [--sizes 160 192 224]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from matcher.embedding import (
    DEFAULT_BACKBONE,
    DEFAULT_INPUT_SIZE,
    Embedder,
    best_threshold,
    pretrained_checkpoint,
)
from matcher.embedding.preprocessing import View

BACKBONES = ("efficientnet-lite0", "efficientnet-lite2", "efficientnet-b2")
BASELINE = ("efficientnet-lite0", 224, 1)
GOAL = 60.0


def lookalike_views(rng: np.random.Generator, per_identity: int = 8) -> tuple[list[View], list[str]]:
    """Eight identities of striped discs on 320x240 noise frames: 2 stripe counts x 2 palettes x appendage.

    The stripe period is relative to the disc's radius (5 or 8 stripes per radius) because preprocessing
    normalises object size: a fixed pixel period would make the two stripe identities overlap.
    """
    views: list[View] = []
    labels: list[str] = []
    yy, xx = np.mgrid[:240, :320]
    for stripes_per_radius in (5, 8):
        for palette in ((230, 120, 30, 40, 60, 200), (200, 60, 40, 40, 160, 90)):
            for appendage in (False, True):
                name = f"s{stripes_per_radius}-{palette[0]}-{'a' if appendage else 'n'}"
                for _ in range(per_identity):
                    rgb = rng.integers(0, 256, size=(240, 320, 3), dtype=np.uint8)
                    r = int(rng.integers(30, 60))
                    cy, cx = int(rng.integers(r + 20, 240 - r - 20)), int(rng.integers(r + 40, 320 - r - 40))
                    mask = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
                    if appendage:  # an "armrest": a bar sticking out on one side
                        mask |= (abs(yy - cy) < r // 6) & (xx > cx) & (xx < cx + r + r // 2)
                    period = max(2, r // stripes_per_radius)
                    stripes = (yy // period) % 2 == 0
                    shade = rng.uniform(0.8, 1.2)  # lighting changes between views
                    a = np.clip(np.array(palette[:3]) * shade, 0, 255)
                    b = np.clip(np.array(palette[3:]) * shade, 0, 255)
                    colour = np.where(stripes[..., None], a, b).astype(np.uint8)
                    rgb[mask] = colour[mask]
                    views.append((rgb, mask))
                    labels.append(name)
    return views, labels


def crops_per_second(embedder: Embedder, crops: np.ndarray, seconds: float) -> tuple[float, float]:
    """(best, median) rate of repeated timed passes over ``crops`` after one warm-up pass.

    On a shared machine the best pass is the least disturbed one, the closest to what the model costs.
    """
    embedder.embed_crops(crops)
    rates: list[float] = []
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline or len(rates) < 3:
        t0 = time.perf_counter()
        embedder.embed_crops(crops)
        rates.append(len(crops) / (time.perf_counter() - t0))
    return max(rates), statistics.median(rates)


def main(threads: int, seconds: float, sizes: list[int], backbones: list[str]) -> None:
    """Run every measurement, print one line each and the summary."""
    torch.set_num_threads(threads)
    # Random-init B2 activations underflow into denormals, which CPUs compute ~20x slower; flushing them
    # measures the architecture, not the underflow (trained weights do not live there).
    torch.set_flush_denormal(True)
    rng = np.random.default_rng(0)
    views, labels = lookalike_views(rng)
    print(f"torch {torch.__version__}, {threads} threads, {seconds:.1f} s per figure; best and median pass")
    print("note: the machine may be shared; figures move by tens of percent between runs")
    results: dict[tuple[str, int, int], float] = {}
    medians: dict[tuple[str, int, int], float] = {}
    proxy: dict[tuple[str, int], float] = {}
    for name in backbones:
        for size in sizes:
            ckpt = pretrained_checkpoint(name, input_size=size)
            embedder = Embedder(ckpt, batch_size=16)
            proxy[(name, size)] = best_threshold(embedder.embed_views(views), labels).f1
            crops = embedder.crops(views[:16])
            for batch in (1, 16):
                embedder.batch_size = batch
                results[(name, size, batch)], medians[(name, size, batch)] = crops_per_second(embedder, crops, seconds)
    base = results.get(BASELINE)
    print(
        f"{'backbone':<20}{'px':>5}{'batch':>7}{'crops/s':>9}{'median':>8}{'ms/crop':>9}{'vs base':>9}"
        f"{'proxy F1':>10}{'F1/ms':>8}"
    )
    for (name, size, batch), rate in results.items():
        ratio = f"{rate / base:.2f}x" if base else "-"
        print(
            f"{name:<20}{size:>5}{batch:>7}{rate:>9.1f}{medians[(name, size, batch)]:>8.1f}{1000 / rate:>9.2f}"
            f"{ratio:>9}{proxy[(name, size)]:>10.3f}{proxy[(name, size)] * rate / 1000:>8.3f}"
        )
    embedder = Embedder(pretrained_checkpoint(DEFAULT_BACKBONE, input_size=DEFAULT_INPUT_SIZE), batch_size=16)
    embedder.embed_views(views[:16])
    e2e, prep_ms = 0.0, float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        embedder.embed_views(views)
        e2e = max(e2e, len(views) / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        embedder.crops(views)
        prep_ms = min(prep_ms, 1000 * (time.perf_counter() - t0) / len(views))
    print(
        f"end to end (320x240 frame + mask -> embedding), default, batch 16: {e2e:.1f} crops/s, "
        f"of which preprocessing {prep_ms:.2f} ms/crop"
    )
    default = results.get((DEFAULT_BACKBONE, DEFAULT_INPUT_SIZE, 16))
    verdict = "meets" if default is not None and min(default, e2e) >= GOAL else "misses"
    shown = f"{default:.1f}" if default is not None else "n/a"
    base_txt = f"{base:.1f}" if base else "n/a"
    ratio = f"{default / base:.2f}x" if default is not None and base else "n/a"
    print(
        f"SUMMARY default {DEFAULT_BACKBONE}@{DEFAULT_INPUT_SIZE}px batch 16: {shown} crops/s model-only "
        f"({ratio} the lite0@224 batch-1 baseline of {base_txt}), {e2e:.1f} end to end: {verdict} the "
        f"{GOAL:.0f} crops/s goal"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=1.5)
    parser.add_argument("--sizes", type=int, nargs="+", default=[160, 192, 224])
    parser.add_argument("--backbones", nargs="+", default=list(BACKBONES), choices=BACKBONES)
    args = parser.parse_args()
    if 224 not in args.sizes or "efficientnet-lite0" not in args.backbones:
        print("note: lite0 at 224 px not in this run, so there is no baseline ratio")
    main(args.threads, args.seconds, args.sizes, args.backbones)
