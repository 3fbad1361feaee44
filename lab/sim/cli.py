"""``react-sg simulate SCENE --sessions N --out DIR [--seed S] [--contact-sheet PATH] [--stream ...]``.

The service's CLI wires this in as a subcommand (``add_arguments`` then ``run``); ``python -m
lab.sim.cli`` runs it alone. Progress goes through logging; the one-line summary is printed.
``--stream`` then sends every session to a running service over zenoh, as a live robot would
(``react_sg_client.publisher``), and prints each final change set's counts.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from lab.sim.contact_sheet import make_contact_sheet
from lab.sim.output import DEFAULT_OUT, simulate_scene
from lab.sim.robot import CameraSettings, RobotSettings
from lab.sim.scenes import REPLICAS, scene_from_name
from react_sg_client.errors import ClientError
from react_sg_client.session import SessionData

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``simulate`` arguments to ``parser``."""
    parser.add_argument(
        "scene",
        help=f"one of {', '.join(REPLICAS)}, or 'generated[:objects=40,size=10x8,seed=3,p_remove=0.1,additions=2]' "
        "('family=identity' for the identity scene family)",
    )
    parser.add_argument("--sessions", type=int, default=2, help="number of sessions (default 2, as in the paper)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"data directory (default {DEFAULT_OUT})")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: fixed per scene)")
    parser.add_argument("--width", type=int, default=320, help="frame width in pixels (default 320)")
    parser.add_argument("--height", type=int, default=240, help="frame height in pixels (default 240)")
    parser.add_argument("--force", action="store_true", help="render again even when cached")
    parser.add_argument(
        "--contact-sheet", type=Path, default=None, metavar="PATH", help="also write a contact sheet PNG"
    )
    stream = parser.add_argument_group("streaming to a service over zenoh")
    stream.add_argument("--stream", action="store_true", help="stream the sessions to a running service")
    stream.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint, e.g. tcp/127.0.0.1:7447"
    )
    stream.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint to listen on")
    stream.add_argument("--prefix", default="react", help="zenoh key prefix (default react)")
    stream.add_argument(
        "--token",
        default=os.environ.get("REACT_TOKEN"),
        help="the robot's API key (default: $REACT_TOKEN); needed when the service runs with auth",
    )
    stream.add_argument(
        "--zenoh-user",
        default=os.environ.get("REACT_ZENOH_USER"),
        help="zenoh user/password login where the router or service requires one (default: $REACT_ZENOH_USER)",
    )
    stream.add_argument(
        "--zenoh-password",
        default=os.environ.get("REACT_ZENOH_PASSWORD"),
        help="the zenoh password (default: $REACT_ZENOH_PASSWORD; prefer the variable: arguments show in ps)",
    )
    stream.add_argument("--zenoh-config", default=None, help="a zenoh JSON5 config file these flags amend")
    stream.add_argument("--map", default=None, help="map name to stream as (default: the scene's name)")
    stream.add_argument("--snapshot-every", type=int, default=5, help="frames between object-layer snapshots")
    stream.add_argument("--visual-threshold", type=float, default=None, help="γ for these sessions (default: map's)")
    stream.add_argument("--end-timeout", type=float, default=120.0, help="seconds to wait for each change set")


def run(args: argparse.Namespace) -> int:
    """Simulate the scene as ``args`` say; returns the process exit status (0 ok, 2 bad scene spec)."""
    try:
        spec = scene_from_name(args.scene, sessions=args.sessions, seed=args.seed)
    except ClientError as exc:
        logger.error("%s", exc)
        return 2
    settings = RobotSettings(camera=CameraSettings(width=args.width, height=args.height))
    started = time.perf_counter()
    result = simulate_scene(spec, args.out, settings, force=args.force)
    if args.contact_sheet is not None:
        make_contact_sheet(result.load_sessions(), args.contact_sheet)
    counts = [len(s) for s in result.ground_truth.sessions]
    # A CLI talks to people on stdout; pyproject's T20 exemption names clients/cli*.py, not this path.
    print(  # noqa: T201
        f"{spec.name}: {len(counts)} sessions with {counts} objects in {result.directory} "
        f"({'rendered' if result.rendered else 'cached'}, {time.perf_counter() - started:.1f} s)"
    )
    if args.stream:
        sessions = result.load_sessions()
        if args.map is not None:
            sessions = [replace(data, map_name=args.map) for data in sessions]
        return _stream(args, sessions)
    return 0


def _stream(args: argparse.Namespace, sessions: list[SessionData]) -> int:
    """Stream the sessions; 0 when every one was applied, 2 when the service refused or did not answer."""
    # Imported here: plain simulation must not need zenoh.
    from react_sg_client.publisher import PublishError, publish_sessions
    from react_sg_client.wire import SessionParameters, WireError, zenoh_config

    try:
        config = zenoh_config(
            listen=args.listen,
            connect=args.connect,
            config_file=args.zenoh_config,
            user=args.zenoh_user or None,
            password=args.zenoh_password or None,
        )
        parameters = SessionParameters(visual_threshold=args.visual_threshold)
        results = publish_sessions(
            config,
            sessions,
            prefix=args.prefix,
            token=args.token or None,
            snapshot_every=args.snapshot_every,
            parameters=parameters,
            end_timeout_s=args.end_timeout,
        )
    except (PublishError, WireError, ClientError, ValueError) as exc:
        # A refused key, an unreachable service: the user's to fix, so one line and exit code 2.
        logger.error("streaming failed: %s", " ".join(str(exc).split()))
        return 2
    for data, outcome in zip(sessions, results, strict=True):
        final = outcome.final.change_set
        print(  # noqa: T201
            f"{data.session_id}: {len(final.matched)} matched, {len(final.absent)} absent, {len(final.new)} new "
            f"(ΣD {final.total_travel_distance:.2f} m, {len(outcome.provisional)} provisional change sets)"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point (the service CLI is the usual one)."""
    parser = argparse.ArgumentParser(prog="react-sg simulate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
