"""Simulate a scene onto disk, cached: one dump per session, ground truth, reference ``.yml`` files.

::

    OUT/SCENE/
      session_1/ ... session_N/      dumps (see react_sg_client.dump)
      ground_truth.json              instance identities per session (lab.sim.ground_truth)
      gt_SCENE.yml                   sessions 1 → 2 in the reference format; gt_SCENE_i_j.yml for later pairs
      truth_i_j.json                 sessions i → j = i + 1 at instance level (react-sg-truth/1), kinds included
      cache_key.json                 what was rendered; a matching key skips rendering next time

Data directories are outputs (``var/sim`` by default, gitignored), never committed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

from lab.sim.ground_truth import GroundTruth, from_placements, pair_truth, reference_yaml
from lab.sim.robot import RobotSettings, render_session
from lab.sim.scenes import SceneSpec
from react_sg_client.dump import SESSION_FILE, read_dump, write_dump
from react_sg_client.session import SessionData

logger = logging.getLogger(__name__)

#: Bump when rendering or the layout changes in a way that makes cached outputs stale.
RENDER_VERSION = 2
DEFAULT_OUT = Path("var/sim")


@dataclass(frozen=True)
class SimulatedScene:
    """Where a simulated scene lies on disk, and its ground truth."""

    directory: Path
    session_dirs: tuple[Path, ...]
    ground_truth: GroundTruth
    rendered: bool

    def load_sessions(self) -> list[SessionData]:
        """Read every session dump back."""
        return [read_dump(path) for path in self.session_dirs]


def cache_key(spec: SceneSpec, settings: RobotSettings) -> str:
    """A digest of everything that decides the rendered pixels."""
    described = asdict(spec)
    if not spec.walks:  # scenes from before per-session walks keep their keys, and so their caches
        del described["walks"]
    blob = json.dumps(
        {"version": RENDER_VERSION, "spec": described, "settings": asdict(settings)}, sort_keys=True, default=str
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def simulate_scene(
    spec: SceneSpec, out: Path = DEFAULT_OUT, settings: RobotSettings | None = None, *, force: bool = False
) -> SimulatedScene:
    """Render every session of ``spec`` into ``out / spec.name`` unless a matching cache is already there."""
    settings = settings or RobotSettings()
    directory = out / spec.name
    session_dirs = tuple(directory / f"session_{i + 1}" for i in range(len(spec.sessions)))
    key = cache_key(spec, settings)
    key_file = directory / "cache_key.json"
    truth_file = directory / "ground_truth.json"
    cached = key_file.exists() and truth_file.exists() and all(d.is_dir() for d in session_dirs)
    if not force and cached and json.loads(key_file.read_text()).get("key") == key:
        logger.info("%s: cached in %s", spec.name, directory)
        truth = GroundTruth.from_json(json.loads(truth_file.read_text()))
        # Scenes cached before the instance-level truth files existed get them now (no rendering needed).
        _write_pair_truths(directory, session_dirs, truth)
        return SimulatedScene(directory, session_dirs, truth, rendered=False)
    directory.mkdir(parents=True, exist_ok=True)
    key_file.unlink(missing_ok=True)  # a half-written directory must never look cached
    triples = []
    for index, session_dir in enumerate(session_dirs):
        started = time.perf_counter()
        rendered = render_session(spec, index, settings)
        write_dump(rendered.session, session_dir)
        types = {p.instance: p.type_name for p in spec.sessions[index]}
        triples.append([(s, i, types[i]) for s, i in rendered.identities.items()])
        logger.info("%s session %d rendered and written in %.1f s", spec.name, index + 1, time.perf_counter() - started)
    truth = from_placements(spec.name, triples)
    truth_file.write_text(json.dumps(truth.to_json(), indent=1))
    for a in range(len(spec.sessions) - 1):
        name = f"gt_{spec.name}.yml" if a == 0 else f"gt_{spec.name}_{a + 1}_{a + 2}.yml"
        (directory / name).write_text(yaml.safe_dump(reference_yaml(truth, a, a + 1), default_flow_style=False))
    _write_pair_truths(directory, session_dirs, truth)
    key_file.write_text(json.dumps({"key": key, "scene": spec.name, "seed": spec.seed}))
    return SimulatedScene(directory, session_dirs, truth, rendered=True)


def pair_truth_path(directory: Path, a: int, b: int) -> Path:
    """Where the instance-level truth of sessions ``a`` → ``b`` (0-based) of a simulated scene lies."""
    return directory / f"truth_{a + 1}_{b + 1}.json"


def _write_pair_truths(directory: Path, session_dirs: tuple[Path, ...], truth: GroundTruth) -> None:
    ids = [json.loads((d / SESSION_FILE).read_text(encoding="utf-8"))["session_id"] for d in session_dirs]
    for a in range(len(session_dirs) - 1):
        data = pair_truth(truth, a, a + 1, (ids[a], ids[a + 1])).to_json()
        # One field a line, each on one line: a pair per line would take four with indent.
        text = "{\n" + ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in data.items()) + "\n}\n"
        pair_truth_path(directory, a, a + 1).write_text(text, encoding="utf-8")
