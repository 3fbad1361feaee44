"""Retention: bytes a reduced frame keeps, against the whole frames and against a crop per view, in one run.

One session of ``--objects`` objects x ``--views`` views on ``--frames`` frames of 320x240 (smooth PNGs with
camera-like noise and box masks, as ``benchmarks/online_latency.py`` makes them). For each frame: its PNG as
stored (the baseline), the frame reduced to the pixels under its views' masks as retention stores it
(``service.pixels.reduced_frame``), and, for comparison, a PNG crop per view (what ``GET .../views/{id}.png``
serves), which is what a per-view design would store. No database: the figures are image bytes only, so it
runs in seconds. Goal: the reduced frames are smaller than the whole frames and than the per-view crops.

Run: ``.venv/bin/python benchmarks/retention_storage.py [--objects 50] [--views 20] [--frames 20]``
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
from online_latency import _frames, _session

from service.convert import decode_image, frame_record, observation_records, view_mask
from service.pixels import encode_png, masked_crop, reduced_frame


def main(args: argparse.Namespace) -> None:
    rng = np.random.default_rng(args.seed)
    data = _session("retention", args.objects, args.views, _frames(args.frames, rng), rng, shift=0.2)
    frames = {record.external_id: record for record in (frame_record(f) for f in data.frames)}
    views: dict[str, list[tuple[tuple[int, int, int, int], bytes]]] = defaultdict(list)
    for observation in observation_records(data):
        for view in observation.views:
            views[view.frame_external_id].append((view.mask_box, view.mask))
    whole = reduced = crops = 0
    coverage = []
    for external_id, record in frames.items():
        rgb = decode_image(record.image)
        on_frame = views.get(external_id, [])
        whole += len(record.image)
        reduced += len(reduced_frame(record.image, on_frame))
        crops += sum(len(encode_png(masked_crop(rgb, box, packed))) for box, packed in on_frame)
        covered = np.zeros(rgb.shape[:2], dtype=bool)
        for box, packed in on_frame:
            covered |= view_mask(box, packed, record.width, record.height)
        coverage.append(float(covered.mean()))
    mib = 2**20
    print(f"{len(frames)} frames, {sum(len(v) for v in views.values())} views, masks cover {np.mean(coverage):.0%}")
    print(f"whole frames (baseline)  {whole / mib:7.2f} MiB")
    print(f"reduced frames           {reduced / mib:7.2f} MiB  {reduced / whole:.2f}x the baseline")
    print(f"a crop per view          {crops / mib:7.2f} MiB  {crops / whole:.2f}x the baseline")
    verdict = "met" if reduced < whole and reduced < crops else "missed"
    print(
        f"summary: reduced frames keep {reduced / whole:.0%} of the frames' bytes "
        f"(crops per view {crops / whole:.0%}); goal {verdict}"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--views", type=int, default=20, help="views per object")
    parser.add_argument("--frames", type=int, default=20, help="frames per session")
    parser.add_argument("--seed", type=int, default=0)
    main(parser.parse_args())
