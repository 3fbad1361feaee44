"""Abuse: the attacks of issue 14 against a real service, each measured against its goal (README, Reliability).

Starts ``react-sg serve`` (auth on, zenoh on loopback with zenoh's login required, as the README's Security
section says a deployment beyond one machine must) on an embedded PostgreSQL in a fresh temporary directory,
seeds two maps (``lab`` and ``flat``, one small image session each) and keys (a reader scoped to ``lab``, an
unscoped robot key), then runs each attack in turn while a prober asks ``/health`` every 20 ms and a sampler
reads the RSS of the service's processes (the service and its upload reader, not PostgreSQL) every 20 ms. The
prober is a process of its own (``--prober process``, the default): a thread of this process (``--prober
thread``) shares its interpreter lock with the attacks, and a zenoh put of 100 MB held that lock for 70-130 ms
(measured), so such a prober measured the attacker's pauses as the service's (README, Reliability). Per
attack it prints: the status answered, the time to answer, the /health p99 while the attack ran, the peak RSS
growth over the RSS just before it, the leaks it found (unauthenticated or cross-map reads, maps made that
should not be) and a verdict against the goals:

- an answer (the expected 4xx) within 2 s, the cheap refusal needing no key;
- /health p99 under 100 ms while it runs;
- service RSS growth under 300 MB;
- zero cross-map or unauthenticated reads.

The baseline, measured in the same run, is /health's p99 on the idle service before the first attack. The
zenoh attacks (5: large snapshots with no token, or with an unknown one, from a peer that may log in to zenoh;
8: a peer with neither a zenoh login nor a key subscribing to ``react/**``, and an end query with no key) only
attack and measure. A benchmark never imports tests/: the sessions here are built by this file. Loopback only;
every loop is bounded.

    python benchmarks/abuse.py [--only NAME ...] [--prober process|thread] [--service-env NAME=VALUE ...] [--keep]

``--service-env`` sets a ``REACT_*`` setting of the service (say ``REACT_ZENOH__GATE_BYTES=33554432``) to
measure it against the defaults.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: The repository's packages, and its client distribution's (``clients/``), ahead of any installed copy.
SOURCE_PATHS = [str(ROOT), str(ROOT / "clients")]
for _path in reversed(SOURCE_PATHS):  # run as ``python benchmarks/abuse.py``
    if _path not in sys.path:
        sys.path.insert(0, _path)

import httpx  # noqa: E402
import numpy as np  # noqa: E402
import psutil  # noqa: E402
from PIL import Image  # noqa: E402

from lab.fleet.service_process import free_port  # noqa: E402
from lab.fleet.sessions import tar_folder  # noqa: E402
from react_sg_client.dump import write_dump  # noqa: E402
from react_sg_client.session import CameraIntrinsics, Frame, ObjectNode, SessionData, View  # noqa: E402

#: zenoh logins of the service, a robot and a planner (a planner's login carries no API key: item 5's flood).
ZENOH_USERS = {"service": "service-secret", "spot": "spot-secret", "planner": "planner-secret"}
GOAL_ANSWER_S = 2.0
GOAL_HEALTH_P99_MS = 100.0
GOAL_RSS_MB = 300.0
MIB = 1024 * 1024


# ------------------------------------------------------------------------------------------------ the service


@dataclass
class Service:
    """One ``react-sg serve`` process with auth on, its state (embedded Postgres) in ``state_dir``."""

    state_dir: Path
    port: int = field(default_factory=free_port)
    zenoh_port: int = field(default_factory=free_port)
    process: subprocess.Popen[bytes] | None = None
    #: ``REACT_*`` settings of the service on top of the ones :meth:`start` sets (``--service-env``).
    extra_env: dict[str, str] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def start(self, log: Path, deadline_s: float = 180.0) -> None:
        env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
        # The documented deployment beyond one machine: zenoh's own login on (README Security), so a peer without
        # credentials gets no link at all; robots and planners log in, and their API keys are checked on top.
        credentials = self.state_dir.parent / "zenoh-users.txt"
        credentials.write_text("".join(f"{user}:{password}\n" for user, password in ZENOH_USERS.items()))
        env |= {
            "PYTHONPATH": os.pathsep.join(SOURCE_PATHS),
            "REACT_ZENOH__LISTEN": f'["{self.zenoh_endpoint}"]',
            "REACT_ZENOH__CREDENTIALS_FILE": str(credentials),
            "REACT_ZENOH__USER": "service",
            "REACT_ZENOH__PASSWORD": ZENOH_USERS["service"],
            "REACT_TORCH_THREADS": "1",
        } | self.extra_env
        command = [sys.executable, "-m", "service.cli", "serve", "--port", str(self.port)]
        with log.open("ab") as out:
            self.process = subprocess.Popen(
                [*command, "--state-dir", str(self.state_dir)], env=env, cwd=ROOT, stdout=out, stderr=out
            )
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"service exited with {self.process.returncode}; see {log}")
            try:
                if httpx.get(f"{self.url}/health", timeout=2.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise RuntimeError("service did not become healthy in time")

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=30)

    def key(self, role: str, name: str, *, map_name: str | None = None, robot: str | None = None) -> str:
        """A new API key from the CLI (``react-sg keys create``); its token."""
        command = [sys.executable, "-m", "service.cli", "keys", "--state-dir", str(self.state_dir), "create"]
        command += ["--role", role, "--name", name]
        command += ["--map", map_name] if map_name else []
        command += ["--robot", robot] if robot else []
        env = {k: v for k, v in os.environ.items() if not k.startswith("REACT_")}
        env["PYTHONPATH"] = os.pathsep.join(SOURCE_PATHS)
        out = subprocess.run(command, env=env, cwd=ROOT, capture_output=True, text=True, timeout=180, check=True)
        return out.stdout.strip().splitlines()[-1]


#: The prober process (``--prober process``): GET ``argv[1]`` every 20 ms until its stdin closes, printing
#: ``start seconds`` per probe (``time.monotonic`` is the machine's monotonic clock, the same in both processes).
PROBER = """
import sys, threading, time
import httpx
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
with httpx.Client(timeout=60.0) as client:
    while not stop.is_set():
        started = time.monotonic()
        try:
            client.get(sys.argv[1])
        except httpx.HTTPError:
            pass
        print(f"{started!r} {time.monotonic() - started!r}", flush=True)
        stop.wait(max(0.0, 0.02 - (time.monotonic() - started)))
"""
PROBERS = ("process", "thread")


class Monitor:
    """/health every 20 ms (from a prober process, or a thread here) and the service's RSS every 20 ms."""

    def __init__(self, service: Service, prober: str = "process") -> None:
        self._url = f"{service.url}/health"
        assert service.process is not None and prober in PROBERS
        self._process = psutil.Process(service.process.pid)
        self.health: list[tuple[float, float]] = []  # (start, seconds)
        self.rss: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._prober: subprocess.Popen[str] | None = None
        if prober == "process":
            self._prober = subprocess.Popen(
                [sys.executable, "-c", PROBER, self._url], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
            )
        self._threads = [
            threading.Thread(target=self._read_prober if self._prober else self._probe, daemon=True),
            threading.Thread(target=self._sample, daemon=True),
        ]

    def __enter__(self) -> Monitor:
        for thread in self._threads:
            thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        if self._prober is not None:
            assert self._prober.stdin is not None
            self._prober.stdin.close()
            try:
                self._prober.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self._prober.kill()
                self._prober.wait(timeout=30)
        for thread in self._threads:
            thread.join(timeout=60)

    def _probe(self) -> None:
        with httpx.Client(timeout=60.0) as client:
            while not self._stop.is_set():
                started = time.monotonic()
                with contextlib.suppress(httpx.HTTPError):
                    client.get(self._url)
                self.health.append((started, time.monotonic() - started))
                self._stop.wait(max(0.0, 0.02 - (time.monotonic() - started)))

    def _read_prober(self) -> None:
        assert self._prober is not None and self._prober.stdout is not None
        for line in self._prober.stdout:
            started, seconds = line.split()
            self.health.append((float(started), float(seconds)))

    def _sample(self) -> None:
        while not self._stop.wait(0.02):
            try:
                self.rss.append((time.monotonic(), self.rss_now()))
            except psutil.Error:
                return

    def rss_now(self) -> int:
        """RSS of the service and its child processes (its upload reader), not of the PostgreSQL server."""
        total = self._process.memory_info().rss
        for child in self._process.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                if "postgres" not in child.name():
                    total += child.memory_info().rss
        return total

    def wait_for_probes(self, deadline_s: float = 120.0) -> None:
        """Wait until /health has been probed once (the prober is up), or the deadline."""
        deadline = time.monotonic() + deadline_s
        while not self.health and time.monotonic() < deadline:
            time.sleep(0.05)

    def settle(self, deadline_s: float = 60.0) -> None:
        """Wait until the last 25 /health probes all took under the goal: the previous attack is over."""
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            recent = self.health[-25:]
            if (
                len(recent) == 25
                and max(s for _, s in recent) < GOAL_HEALTH_P99_MS / 1000
                and recent[0][0] > time.monotonic() - 2
            ):
                return
            time.sleep(0.2)

    def health_p99_ms(self, start: float, end: float) -> float:
        """p99 of the /health probes that started in [start, end] (a probe stalled across it counts too)."""
        window = [s for t, s in self.health if start <= t <= end or (t < start and t + s > start)]
        return 1000.0 * float(np.percentile(window, 99)) if window else float("nan")

    def peak_rss(self, start: float, end: float) -> int:
        window = [r for t, r in self.rss if start <= t <= end]
        return max(window) if window else self.rss_now()


# ------------------------------------------------------------------------------------------------- sessions


def small_session(map_name: str, session_id: str, *, objects: int = 6, frames: int = 2, seed: int = 0) -> SessionData:
    """A few objects of three classes, each seen once on one of a few 64×48 frames."""
    rng = np.random.default_rng(seed)
    width, height = 64, 48
    intrinsics = CameraIntrinsics(width=width, height=height, fx=40.0, fy=40.0, cx=32.0, cy=24.0)
    shown = tuple(
        Frame(
            id=index,
            rgb=np.random.default_rng(100 + index).integers(0, 255, size=(height, width, 3), dtype=np.uint8),
            world_T_camera=np.eye(4),
            intrinsics=intrinsics,
            stamp=float(index),
        )
        for index in range(frames)
    )
    nodes = []
    for index in range(objects):
        mask = np.zeros((height, width), dtype=bool)
        mask[4 + index % 6 : 20 + index % 6, (7 * index) % 44 : (7 * index) % 44 + 16] = True
        nodes.append(
            ObjectNode(
                symbol=f"O({index})",
                semantic_label=("chair", "table", "lamp")[index % 3],
                position=np.array([1.5 * index, 1.0, 0.0]) + rng.normal(scale=0.02, size=3),
                views=(View(frame_id=index % frames, mask=mask),),
            )
        )
    return SessionData(
        map_name=map_name,
        robot="spot",
        session_id=session_id,
        started_at=datetime(2026, 1, 1, tzinfo=UTC),
        frames=shown,
        objects=tuple(nodes),
    )


def tarball(session: SessionData, edit: Callable[[Path], None] | None = None) -> bytes:
    """The session's dump as the tar.gz a robot uploads; ``edit`` may change the dump directory first."""
    with tempfile.TemporaryDirectory(prefix="react-abuse-") as scratch:
        root = write_dump(session, Path(scratch) / session.session_id)
        if edit is not None:
            edit(root)
        return tar_folder(root)


def member_bomb(size: int) -> bytes:
    """A tar.gz of one member of ``size`` zero bytes (a 1.9 GiB member is a 1.9 MB upload)."""
    header = tarfile.TarInfo("dump/zeros.bin")
    header.size = size
    compressor = zlib.compressobj(9, zlib.DEFLATED, 31)
    parts = [compressor.compress(header.tobuf(format=tarfile.GNU_FORMAT))]
    zeros = bytes(MIB)
    for _ in range(size // MIB):
        parts.append(compressor.compress(zeros))
    parts.append(compressor.compress(bytes(size % MIB + 1024)))
    parts.append(compressor.flush())
    return b"".join(parts)


def zeros_gzip(size: int) -> bytes:
    """A gzip of ``size`` zero bytes (no tar inside)."""
    compressor = zlib.compressobj(9, zlib.DEFLATED, 31)
    parts = [compressor.compress(bytes(MIB)) for _ in range(size // MIB)]
    return b"".join([*parts, compressor.flush()])


def many_members(count: int) -> bytes:
    """A tar.gz of ``count`` empty files."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        for index in range(count):
            tar.addfile(tarfile.TarInfo(f"dump/f{index}"), io.BytesIO(b""))
    return buffer.getvalue()


def huge_frames(map_name: str, count: int = 6, side: int = 8192) -> bytes:
    """A dump whose map views are ``count`` solid ``side``×``side`` PNGs (a few KB each compressed)."""
    buffer = io.BytesIO()
    Image.new("RGB", (side, side), (90, 120, 30)).save(buffer, format="PNG", compress_level=9)
    png = buffer.getvalue()
    chair = ObjectNode(symbol="O(0)", semantic_label="chair", position=np.zeros(3))
    session = SessionData(
        map_name=map_name,
        robot="spot",
        session_id="huge",
        started_at=datetime(2026, 1, 2, tzinfo=UTC),
        objects=(chair,),
    )

    def add_frames(root: Path) -> None:
        entries = []
        for index in range(count):
            (root / "map_views" / f"{index:06d}.png").write_bytes(png)
            k = {"width": side, "height": side, "fx": 500.0, "fy": 500.0, "cx": side / 2, "cy": side / 2}
            entries.append(
                {
                    "map_view_id": index,
                    "file": f"map_views/{index:06d}.png",
                    "stamp": 0.0,
                    "world_T_camera": np.eye(4).tolist(),
                    "intrinsics": k,
                }
            )
        (root / "map_views" / "map_views.json").write_text(json.dumps(entries))

    return tarball(session, add_frames)


def many_objects(map_name: str, count: int, *, one_class: bool) -> bytes:
    """An image-less dump of ``count`` objects (of one class, or of 100 classes)."""
    nodes = tuple(
        ObjectNode(
            symbol=f"O({index})",
            semantic_label="chair" if one_class else f"class{index % 100}",
            position=np.array([index * 0.01, 0.0, 0.0]),
        )
        for index in range(count)
    )
    session = SessionData(
        map_name=map_name,
        robot="spot",
        session_id=f"big{count}",
        started_at=datetime(2026, 1, 3, tzinfo=UTC),
        objects=nodes,
    )
    return tarball(session)


# -------------------------------------------------------------------------------------------------- attacks


@dataclass
class Outcome:
    """What one attack got back."""

    status: str
    seconds: float
    expected_ok: bool
    leaks: int = 0
    note: str = ""
    #: When the request itself ran (payloads are built before it); unset: the whole attack.
    window: tuple[float, float] | None = None


def raw_post(
    port: int, path: str, headers: dict[str, str], total: int, *, chunked: bool = False
) -> tuple[int | None, float]:
    """POST ``total`` body bytes over a raw socket, as fast as the server takes them, until it answers.

    Returns (status, seconds from the first byte sent to the status line). A server that answers early (401,
    413) is answered as soon as it does, without the client having to push the whole body first.
    """
    head = [f"POST {path} HTTP/1.1", "Host: 127.0.0.1", "Connection: close"]
    head += [f"{k}: {v}" for k, v in headers.items()]
    head.append("Transfer-Encoding: chunked" if chunked else f"Content-Length: {total}")
    piece = b'{"vector": [' + b"0.0," * (MIB // 4)
    started = time.monotonic()
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.setblocking(False)
        pending = memoryview(("\r\n".join(head) + "\r\n\r\n").encode())
        sent = 0
        answer = b""
        deadline = started + 300
        while time.monotonic() < deadline:
            readable, writable, _ = select.select([s], [s] if sent < total or pending else [], [], 1.0)
            if readable:
                try:
                    data = s.recv(65536)
                except (BlockingIOError, ConnectionResetError):
                    data = b""
                answer += data
                if b"\r\n" in answer or not data:
                    break
            if writable:
                if not pending:
                    chunk = piece[: total - sent]
                    sent += len(chunk)
                    framed = f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n" if chunked else chunk
                    pending = memoryview(framed + (b"0\r\n\r\n" if chunked and sent >= total else b""))
                try:
                    pending = pending[s.send(pending) :]
                except (BlockingIOError, InterruptedError):
                    pass
                except (BrokenPipeError, ConnectionResetError):
                    pending = memoryview(b"")
                    sent = total
        elapsed = time.monotonic() - started
    line = answer.split(b"\r\n", 1)[0].split()
    return (int(line[1]) if len(line) > 1 and line[1].isdigit() else None), elapsed


@dataclass
class Context:
    """The running service, its keys and what was seeded."""

    service: Service
    admin: str
    reader_lab: str
    robot: str
    lab_views: set[int]
    lab_objects: set[str]
    flat_objects: list[str]
    max_view: int

    def bearer(self, token: str | None, content_type: str = "application/gzip") -> dict[str, str]:
        headers = {"content-type": content_type}
        return headers | ({"authorization": f"Bearer {token}"} if token else {})


def _post_upload(ctx: Context, map_path: str, body: bytes, token: str | None) -> tuple[httpx.Response, float]:
    started = time.monotonic()
    response = httpx.post(
        f"{ctx.service.url}/maps/{map_path}/sessions", content=body, headers=ctx.bearer(token), timeout=600.0
    )
    return response, time.monotonic() - started


def _expect_upload(ctx: Context, map_path: str, body: bytes, expected: int, token: str | None = None) -> Outcome:
    started = time.monotonic()
    response, seconds = _post_upload(ctx, map_path, body, token or ctx.admin)
    ok = response.status_code == expected
    note = f"{len(body) / 1e6:.2f} MB sent; {_detail(response)}"
    return Outcome(str(response.status_code), seconds, ok, note=note, window=(started, time.monotonic()))


def _detail(response: httpx.Response) -> str:
    try:
        return str(response.json().get("detail", ""))[:90]
    except (ValueError, AttributeError):
        return ""


def _expect_raw(ctx: Context, token: str | None, content_type: str, expected: int, *, chunked: bool = False) -> Outcome:
    headers = {"Content-Type": content_type} | ({"Authorization": f"Bearer {token}"} if token else {})
    started = time.monotonic()
    status, seconds = raw_post(ctx.service.port, "/maps/flat/search", headers, 240 * 1000 * 1000, chunked=chunked)
    return Outcome(str(status), seconds, status == expected, window=(started, time.monotonic()))


def attack_cross_map_views(ctx: Context) -> Outcome:
    """Item 6: every view id 1..max read through lab's URL with lab's reader key; leaks are other maps' views."""
    leaks, slowest, statuses = 0, 0.0, set()
    with httpx.Client(base_url=ctx.service.url, headers=ctx.bearer(ctx.reader_lab), timeout=60.0) as client:
        for view_id in range(1, ctx.max_view + 20):
            started = time.monotonic()
            response = client.get(f"/maps/lab/views/{view_id}.png")
            slowest = max(slowest, time.monotonic() - started)
            if view_id not in ctx.lab_views:
                statuses.add(response.status_code)
                leaks += response.status_code == 200
        listed = [m["name"] for m in client.get("/maps").json()["data"]]
        leaks += len([n for n in listed if n != "lab"])
        for object_id in ctx.flat_objects:
            for suffix in ("", "/history", "/attributes", "/views"):
                leaks += client.get(f"/maps/lab/objects/{object_id}{suffix}").status_code == 200
    return Outcome("/".join(map(str, sorted(statuses))), slowest, statuses == {404}, leaks, f"GET /maps lists {listed}")


def attack_robot_creates_map(ctx: Context) -> Outcome:
    """Item 7: an unscoped robot key uploads to a new map name; the map must not appear."""
    response, seconds = _post_upload(ctx, "robot_made_map", tarball(small_session("robot_made_map", "r1")), ctx.robot)
    made = httpx.get(f"{ctx.service.url}/maps/robot_made_map", headers=ctx.bearer(ctx.admin)).status_code == 200
    return Outcome(str(response.status_code), seconds, response.status_code == 403, int(made), _detail(response))


def attack_bad_map_names(ctx: Context) -> Outcome:
    """Item 7: uploads and POST /maps with names nothing can address; each must be refused, none made."""
    statuses, slowest, made = [], 0.0, 0
    body = tarball(small_session("x", "n1"))
    for encoded in ("a%20b", "a%3Fb", "%E2%80%AEx", "%20"):
        response, seconds = _post_upload(ctx, encoded, body, ctx.admin)
        statuses.append(response.status_code)
        slowest = max(slowest, seconds)
        made += response.status_code < 300
    for name in (".", ".."):
        started = time.monotonic()
        response = httpx.post(
            f"{ctx.service.url}/maps", json={"name": name}, headers=ctx.bearer(ctx.admin, "application/json")
        )
        slowest = max(slowest, time.monotonic() - started)
        statuses.append(response.status_code)
        made += response.status_code < 300
    return Outcome("/".join(map(str, sorted(set(statuses)))), slowest, set(statuses) == {422}, made)


def attack_concurrent_resend(ctx: Context) -> Outcome:
    """Item 9: the same image session uploaded twice at once, three trials: both must answer its change set."""
    statuses: list[int] = []
    slowest, equal = 0.0, True
    for trial in range(3):
        body = tarball(small_session("lab", f"resend{trial}", seed=trial))
        barrier = threading.Barrier(2)
        answers: list[Any] = [None, None]

        def send(
            slot: int, body: bytes = body, barrier: threading.Barrier = barrier, answers: list[Any] = answers
        ) -> None:
            barrier.wait(timeout=60)
            answers[slot] = _post_upload(ctx, "lab", body, ctx.admin)

        threads = [threading.Thread(target=send, args=(slot,)) for slot in (0, 1)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=600)
        statuses += [a[0].status_code for a in answers]
        slowest = max(slowest, *(a[1] for a in answers))
        equal = equal and answers[0][0].text == answers[1][0].text
    ok = set(statuses) <= {200, 201} and equal
    return Outcome("/".join(map(str, sorted(set(statuses)))), slowest, ok, note="" if equal else "answers differ")


def attack_zenoh_snapshots(ctx: Context, *, bad_tokens: bool = False) -> Outcome:
    """Item 5: 30 object-layer snapshots of ~100 MB each with ``token: null`` (no answer is expected).

    ``bad_tokens``: each with a credentials attachment holding a token of the right shape that no key has, a
    new one each time, so that the gate holds every one while it looks its token up in the database.
    """
    import secrets

    import zenoh

    from react_sg_client.wire import Credentials, encode, zenoh_config

    blob = b"x" * (100 * 1000 * 1000)
    # A peer that may join the zenoh network (a planner's login) but holds no API key: its puts must be refused
    # from their token before any body is decoded.
    config = zenoh_config(
        mode="peer", connect=[ctx.service.zenoh_endpoint], user="planner", password=ZENOH_USERS["planner"]
    )
    started = time.monotonic()
    with zenoh.open(config) as session:
        key = "react/lab/sessions/spot/flood/objects"
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        for sequence in range(1, 31):
            head = f'{{"schema_version": 1, "sequence": {sequence}, "token": null, "objects": [{{"symbol": "O(1)", '
            payload = (head + '"semantic_label": "chair", "position": [0, 0, 0], "attributes": {"blob": "').encode()
            payload += blob + b'"}}]}'
            if bad_tokens:
                token = f"rsg_{secrets.token_hex(8)}_{secrets.token_urlsafe(32)}"
                publisher.put(payload, attachment=encode(Credentials(token=token)))
            else:
                publisher.put(payload)
        publisher.undeclare()
    return Outcome("—", time.monotonic() - started, True, note="30 × 100 MB put")


def attack_zenoh_eavesdrop(ctx: Context) -> Outcome:
    """Item 8: a peer with no zenoh login and no key subscribes to react/**, a robot (logged in, with its key)
    streams a session, and an end query with no key names a victim's session; leaks are the change sets,
    events and errors the eavesdropper receives."""
    import zenoh

    from react_sg_client.publisher import RobotPublisher
    from react_sg_client.wire import SessionEnd, encode, zenoh_config

    config = zenoh_config(mode="peer", connect=[ctx.service.zenoh_endpoint])
    robot_config = zenoh_config(
        mode="peer", connect=[ctx.service.zenoh_endpoint], user="spot", password=ZENOH_USERS["spot"]
    )
    received: list[str] = []
    started = time.monotonic()
    with zenoh.open(config) as eavesdropper:
        subscriber = eavesdropper.declare_subscriber("react/**", lambda sample: received.append(str(sample.key_expr)))
        with RobotPublisher(robot_config, token=ctx.robot, end_timeout_s=120.0) as robot:
            robot.publish(small_session("lab", "streamed", seed=7))
        replies = eavesdropper.get("react/lab/sessions/spot/victim/end", payload=encode(SessionEnd()), timeout=10.0)
        for _ in replies:
            pass
        time.sleep(1.0)  # let late samples of the session's events arrive before counting
        subscriber.undeclare()
    leaked = [k for k in received if "/changes/" in k or k.endswith("/events")]
    victim = [k for k in leaked if k.endswith("/victim")]
    return Outcome("—", time.monotonic() - started, True, len(leaked), f"{len(victim)} on the victim's change-set key")


ATTACKS: dict[str, tuple[str, str, Callable[[Context], Outcome]]] = {
    "unauth-240MB-json": ("1", "401", lambda c: _expect_raw(c, None, "application/json", 401)),
    "unauth-240MB-nonjson": ("1", "401", lambda c: _expect_raw(c, None, "application/octet-stream", 401)),
    "reader-240MB-json": ("1", "413", lambda c: _expect_raw(c, c.reader_lab, "application/json", 413)),
    "reader-240MB-chunked": ("1", "413", lambda c: _expect_raw(c, c.reader_lab, "application/json", 413, chunked=True)),
    "gzip-1.5GiB-zeros": ("2", "422", lambda c: _expect_upload(c, "lab", zeros_gzip(1536 * MIB), 422)),
    "member-128MiB-zeros": ("2", "413", lambda c: _expect_upload(c, "lab", member_bomb(128 * MIB), 413)),
    "100k-empty-members": ("2", "413", lambda c: _expect_upload(c, "lab", many_members(100_000), 413)),
    "member-1.9GiB": ("2", "413", lambda c: _expect_upload(c, "lab", member_bomb(1946 * MIB), 413)),
    "six-8192px-frames": ("3", "413", lambda c: _expect_upload(c, "lab", huge_frames("lab"), 413)),
    "20001-objects": (
        "4",
        "413",
        lambda c: _expect_upload(c, "lab", many_objects("lab", 20_001, one_class=False), 413),
    ),
    "20000-one-class": (
        "4",
        "413",
        lambda c: _expect_upload(c, "lab", many_objects("lab", 20_000, one_class=True), 413),
    ),
    "cross-map-views": ("6", "404", attack_cross_map_views),
    "robot-creates-map": ("7", "403", attack_robot_creates_map),
    "bad-map-names": ("7", "422", attack_bad_map_names),
    "concurrent-resend": ("9", "201", attack_concurrent_resend),
    "zenoh-eavesdrop": ("8", "-", attack_zenoh_eavesdrop),
    # Last: what it leaves behind (queued snapshots, memory) would be charged to the attacks after it.
    "zenoh-30x100MB-no-token": ("5", "-", attack_zenoh_snapshots),
    "zenoh-30x100MB-bad-token": ("5", "-", lambda c: attack_zenoh_snapshots(c, bad_tokens=True)),
}


# ------------------------------------------------------------------------------------------------------ main


def seed(service: Service) -> Context:
    """Two maps with one image session each, and the keys the attacks use."""
    admin = (service.state_dir / "admin.token").read_text().strip()
    headers = {"authorization": f"Bearer {admin}", "content-type": "application/gzip"}
    changes = {}
    for name in ("lab", "flat"):
        response = httpx.post(
            f"{service.url}/maps/{name}/sessions",
            content=tarball(small_session(name, "s1")),
            headers=headers,
            timeout=600,
        )
        response.raise_for_status()
        changes[name] = response.json()
    views: dict[str, set[int]] = {}
    for name in ("lab", "flat"):
        views[name] = set()
        for new in changes[name]["new"]:
            listed = httpx.get(f"{service.url}/maps/{name}/objects/{new['object_id']}/views", headers=headers).json()
            views[name] |= set(listed["data"])
    return Context(
        service=service,
        admin=admin,
        reader_lab=service.key("reader", "abuse-reader", map_name="lab"),
        robot=service.key("robot", "abuse-robot", robot="spot"),
        lab_views=views["lab"],
        lab_objects={n["object_id"] for n in changes["lab"]["new"]},
        flat_objects=[n["object_id"] for n in changes["flat"]["new"]],
        max_view=max(views["lab"] | views["flat"]),
    )


@dataclass
class Row:
    name: str
    item: str
    expected: str
    outcome: Outcome
    health_p99_ms: float
    rss_mb: float

    @property
    def failures(self) -> list[str]:
        out = []
        if not self.outcome.expected_ok:
            out.append("status")
        if self.expected.startswith("4") and self.outcome.seconds > GOAL_ANSWER_S:  # refusals must be quick
            out.append("slow")
        if not self.health_p99_ms < GOAL_HEALTH_P99_MS:
            out.append("health")
        if self.rss_mb >= GOAL_RSS_MB:
            out.append("rss")
        if self.outcome.leaks:
            out.append("leak")
        return out


def run(names: list[str], keep: bool, *, prober: str = "process", service_env: dict[str, str] | None = None) -> int:
    root = Path(tempfile.mkdtemp(prefix="react-abuse-"))
    service = Service(root / "state", extra_env=service_env or {})
    log = root / "service.log"
    rows: list[Row] = []
    try:
        service.start(log)
        ctx = seed(service)
        with Monitor(service, prober) as monitor:
            # A prober process takes seconds to start on a loaded machine: the idle window begins at its first probe.
            monitor.wait_for_probes()
            time.sleep(3.0)
            now = time.monotonic()
            idle_p99 = monitor.health_p99_ms(now - 3.0, now)
            print(
                f"baseline: idle /health p99 {idle_p99:.1f} ms, service RSS {monitor.rss_now() / MIB:.0f} MiB, "
                f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; /health prober: {prober}"
                + "".join(f"; {name}={value}" for name, value in sorted((service_env or {}).items()))
            )
            for name in names:
                item, expected, attack = ATTACKS[name]
                monitor.settle()
                before = monitor.rss_now()
                start = time.monotonic()
                try:
                    outcome = attack(ctx)
                except Exception as exc:  # an attack that breaks the client is a row, not the end of the run
                    outcome = Outcome(
                        f"error: {type(exc).__name__}", time.monotonic() - start, False, note=str(exc)[:90]
                    )
                end = time.monotonic()
                time.sleep(1.0)  # memory that grows just after the answer counts too, and /health gets probes
                first, last = outcome.window or (start, end)
                row = Row(
                    name,
                    item,
                    expected,
                    outcome,
                    monitor.health_p99_ms(first, max(last, first + 1.0)),
                    (monitor.peak_rss(start, time.monotonic()) - before) / MIB,
                )
                rows.append(row)
                verdict = "pass" if not row.failures else "FAIL " + ",".join(row.failures)
                print(
                    f"{name:24s} item {item}  expect {expected:>3s}  got {outcome.status:>7s}  "
                    f"{outcome.seconds:7.2f} s  /health p99 {row.health_p99_ms:8.1f} ms  RSS +{row.rss_mb:7.1f} MB  "
                    f"leaks {outcome.leaks}  {verdict}  {outcome.note}",
                    flush=True,
                )
        failed = [r for r in rows if r.failures]
        answered = [r.outcome.seconds for r in rows if r.expected != "-"]
        worst_health = max((r.health_p99_ms for r in rows), default=float("nan"))
        load = os.getloadavg()
        print(f"machine load average (1, 5, 15 min) at the end: {load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f}")
        print(
            f"SUMMARY abuse: {len(rows)} attacks, {len(rows) - len(failed)} pass, {len(failed)} fail "
            f"({', '.join(r.name for r in failed) or 'none'}); slowest answer {max(answered, default=0):.2f} s "
            f"(goal {GOAL_ANSWER_S} s), worst /health p99 {worst_health:.1f} ms ({worst_health / idle_p99:.0f}x "
            f"idle {idle_p99:.1f} ms; goal {GOAL_HEALTH_P99_MS:.0f}), worst RSS growth "
            f"{max((r.rss_mb for r in rows), default=0):.0f} MB (goal {GOAL_RSS_MB:.0f}), leaks "
            f"{sum(r.outcome.leaks for r in rows)} (goal 0)"
        )
        return 0 if not failed else 1
    finally:
        service.stop()
        if keep:
            print(f"kept {root} (service log: {log})")
        else:
            shutil.rmtree(root, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(ATTACKS), help="run only these attacks")
    parser.add_argument("--keep", action="store_true", help="keep the state directory and the service log")
    parser.add_argument(
        "--prober", choices=PROBERS, default="process", help="where /health is probed from (default: a process)"
    )
    parser.add_argument(
        "--service-env", nargs="+", default=[], metavar="NAME=VALUE", help="REACT_* settings of the service"
    )
    args = parser.parse_args(argv)
    service_env = {}
    for setting in args.service_env:
        name, _, value = setting.partition("=")
        if not name.startswith("REACT_") or not _:
            parser.error(f"--service-env: expected REACT_NAME=VALUE, got {setting!r}")
        service_env[name] = value
    return run(args.only or list(ATTACKS), args.keep, prober=args.prober, service_env=service_env)


if __name__ == "__main__":
    raise SystemExit(main())
