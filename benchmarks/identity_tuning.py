"""Choose react-sg's settings on the identity benchmark's tuning seeds only: a grid, one line per setting.

Each setting runs through ``lab.identity.run_benchmark`` like ``benchmarks/identity_accuracy.py`` and prints
pooled pair accuracy, New / Absent F1 (instance level), F1_all (reference counting), wrong / missed pairs and
ΣD, with the paper's method at γ 0.38 first as the baseline of the same run. Seeds must be tuning seeds; the
held-out set is refused. Renders and view embeddings are read from (or written to) the same caches.

Usage: .venv/bin/python benchmarks/identity_tuning.py --seeds 0 1 2 --gamma 0.38 --cost none 1.5 \\
    --size none 0.2 --novelty none 1.2 --whitening none 3 --calibrated 1.25 --class-cost none chair=0.5 \\
    --large-cost none 0.5 --large-extent 0.5
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

from lab.identity import TUNING_SEEDS, Method, MethodReport, paper_method, prepare_scene, react_sg_method, run_benchmark
from matcher import MatchParameters


def _optional(values: list[str]) -> list[float | None]:
    return [None if v == "none" else float(v) for v in values]


def _class_costs(value: str) -> tuple[tuple[str, float], ...]:
    """``chair=0.5,mug=0.2`` as ``unmatched_cost_by_class`` pairs; ``none`` is no pair."""
    if value == "none":
        return ()
    pairs = []
    for item in value.split(","):
        label, sep, metres = item.partition("=")
        if not sep or not label:
            raise ValueError(f"--class-cost entries are LABEL=METRES, got {item!r}")
        pairs.append((label, float(metres)))
    return tuple(pairs)


def _line(name: str, report: MethodReport) -> str:
    goals = report.goals()
    missed = len(report.wrong) - report.wrong_pairs
    return (
        f"{name:44s} pair {goals[0][1]:.3f}  New F1 {goals[1][1]:.3f}  Absent F1 {goals[2][1]:.3f}  "
        f"F1_all {goals[3][1]:.3f}  wrong/missed {report.wrong_pairs}/{missed}  "
        f"ΣD {report.travel[0]:.1f}/{report.travel[1]:.1f} m"
    )


def main(argv: list[str] | None = None) -> int:
    """Run the grid; exit status 0, or 2 on bad arguments (a held-out seed among them)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--gamma", type=float, nargs="+", default=[0.38])
    parser.add_argument("--cost", nargs="+", default=["none"], help="unmatched_cost values (metres or none)")
    parser.add_argument("--size", nargs="+", default=["none"], help="size_tolerance values (or none)")
    parser.add_argument("--novelty", nargs="+", default=["none"], help="novelty_ratio values (or none)")
    parser.add_argument("--whitening", nargs="+", default=["none"], help="whitening regulariser values (or none)")
    parser.add_argument("--calibrated", nargs="+", default=["none"], help="calibrated γ values, in σ (or none)")
    parser.add_argument(
        "--class-cost", nargs="+", default=["none"], help="per-class Absent/New costs: LABEL=M[,LABEL=M] (or none)"
    )
    parser.add_argument(
        "--large-cost", nargs="+", default=["none"], help="Absent/New cost of large objects' classes (or none)"
    )
    parser.add_argument("--large-extent", type=float, nargs="+", default=[0.5], help="what counts as large (m)")
    parser.add_argument("--sim-out", type=Path, default=Path("var/sim/identity"))
    parser.add_argument("--cache", type=Path, default=Path("var/eval/identity"))
    args = parser.parse_args(argv)
    outside = [s for s in args.seeds if s not in TUNING_SEEDS]
    if outside:
        print(f"identity_tuning: seeds {outside} are not tuning seeds ({TUNING_SEEDS})", file=sys.stderr)
        return 2
    try:
        costs, sizes, novelties = _optional(args.cost), _optional(args.size), _optional(args.novelty)
        whitenings, calibrated = _optional(args.whitening), _optional(args.calibrated)
        class_costs = [_class_costs(v) for v in args.class_cost]
        large_costs = _optional(args.large_cost)
    except ValueError as exc:
        print(f"identity_tuning: {exc}", file=sys.stderr)
        return 2

    from matcher.embedding import load_embedder
    from service.settings import Settings

    embedder = load_embedder(Settings().embedding_model)
    scenes = [prepare_scene(s, embedder, sim_out=args.sim_out, cache_dir=args.cache) for s in args.seeds]
    (baseline,) = run_benchmark(scenes, [paper_method()], sweep=False)
    print(_line("paper, γ 0.38", baseline))
    grid = list(
        itertools.product(
            args.gamma, costs, sizes, novelties, whitenings, calibrated, class_costs, large_costs, args.large_extent
        )
    )
    for gamma, cost, size, novelty, whitening, calibrated_gamma, by_class, large_cost, large_extent in grid:
        params = MatchParameters(
            visual_threshold=gamma,
            unmatched_cost=cost,
            size_tolerance=size,
            novelty_ratio=novelty,
            whitening=whitening,
            calibrated_threshold=calibrated_gamma,
            unmatched_cost_by_class=by_class,
            unmatched_cost_large=large_cost,
            large_extent=large_extent,
        )
        method: Method = react_sg_method(params)
        (report,) = run_benchmark(scenes, [method], sweep=False)
        label = f"γ {gamma} cost {cost} size {size} novelty {novelty} white {whitening} γσ {calibrated_gamma}"
        if large_cost is not None:
            label += f" large≥{large_extent} {large_cost}"
        print(_line(label + (f" {dict(by_class)}" if by_class else ""), report))
    count = len(grid)
    print(f"summary: {count} settings on tuning seeds {args.seeds}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
