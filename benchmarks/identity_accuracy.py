"""Right identities on scenes never tuned on: the held-out identity benchmark, the paper's method as baseline.

Runs the identity scene family (``lab.identity``: variants appearing late, twins replaced, swaps, returns,
small objects changing tables, partial coverage) through what the service does: every view embedded with the
default model, node embedding = median of views, session 1 as the map, session 2 matched against it and
applied, session 3 matched against that. For each method it prints type-level F1 M/N/A (reference counting)
and F1_all, instance-level F1 and pair accuracy, wrong pairs, New and Absent precision and recall, ΣD against
the true ΣD and how many γ of a fixed grid give F1_all = 1; then the issue's goals with verdicts, each method's
error as a ratio of the baseline's (measured in the same run), the wrong pairs, and one summary line.

Renders are cached under ``--sim-out`` and view embeddings under ``--cache`` (keyed by render and model), so a
re-run only matches and scores. Report numbers from ``--set heldout`` only; ``--set tuning`` is for choosing;
``--set replicas`` runs the paper's four replicas (two sessions each) through the same methods.

Usage: .venv/bin/python benchmarks/identity_accuracy.py [--set heldout|tuning] [--scenes N] [--model NAME]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from lab.identity import (
    BASELINE,
    DEFAULT_SCENES,
    METHODS,
    SET_NAMES,
    SceneOutcome,
    benchmark,
    describe,
    format_report,
    seeds_of,
    summary_line,
)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark as the arguments say; exit status 0, or 2 on bad arguments."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--set",
        dest="set_name",
        choices=SET_NAMES,
        default="heldout",
        help="seed set (replicas: the paper's four scenes)",
    )
    parser.add_argument("--scenes", type=int, default=DEFAULT_SCENES, help=f"scenes (default {DEFAULT_SCENES})")
    parser.add_argument("--model", default=None, help="embedding model (default: the service's default)")
    parser.add_argument(
        "--method",
        action="append",
        default=None,
        choices=sorted(METHODS),
        help=f"methods (default: all; {BASELINE} always)",
    )
    parser.add_argument("--sim-out", type=Path, default=Path("var/sim/identity"), help="render cache")
    parser.add_argument("--cache", type=Path, default=Path("var/eval/identity"), help="view-embedding cache")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (per worker)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes rendering and embedding scenes")
    parser.add_argument("--no-sweep", action="store_true", help="skip the γ grid")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary as JSON here")
    parser.add_argument("--wrong", type=int, default=20, help="wrong pairs to list per method (default 20)")
    parser.add_argument(
        "--view-precision",
        choices=("float32", "half"),
        default="half",
        help="half (default): view embeddings rounded through float16, as the store keeps them (migration 0009); "
        "float32: as the model gave them",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        seeds = seeds_of(args.set_name, args.scenes)
    except ValueError as exc:
        print(f"identity_accuracy: {exc}", file=sys.stderr)
        return 2

    from service.settings import Settings

    service = Settings()
    names = [BASELINE, *[m for m in (args.method or METHODS) if m != BASELINE]]
    started = time.perf_counter()

    def ready(k: int, scene: SceneOutcome) -> None:
        print(
            f"[{k}/{len(seeds)}] {scene.name}: {list(scene.nodes)} nodes, {scene.views_embedded} views embedded "
            f"({scene.embed_seconds:.1f} s); {time.perf_counter() - started:.0f} s so far",
            flush=True,
        )

    reports, outcomes = benchmark(
        seeds,
        names,
        args.model or service.embedding_model,
        sim_out=args.sim_out,
        cache_dir=args.cache,
        jobs=args.jobs,
        num_threads=args.threads or service.torch_threads,
        sweep=not args.no_sweep,
        on_scene=ready,
        half_views=args.view_precision == "half",
    )
    print()
    print(format_report(reports, set_name=args.set_name, scene_count=len(outcomes), wrong_limit=args.wrong), end="")
    embedded = sum(o.views_embedded for o in outcomes)
    print(
        f"\nmodel {outcomes[0].model_id if outcomes else '-'}; {len(outcomes)} scenes, {embedded} views embedded now "
        f"(the rest from cache), view embeddings {args.view_precision}; "
        f"wall time {time.perf_counter() - started:.1f} s with {args.jobs} job(s); "
        + ", ".join(f"{r.name} matching {r.seconds:.1f} s" for r in reports)
    )
    if args.json is not None:
        args.json.write_text(json.dumps(describe(reports), indent=1) + "\n", encoding="utf-8")
    print(summary_line(reports, set_name=args.set_name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
