"""Print the runtime subset of requirements.lock: what the service needs, without test and lint tools.

The Docker image installs this (requirements-runtime.lock), not the development lock. Run it in the project's
venv after changing dependencies: ``.venv/bin/python scripts/runtime-lock.py > requirements-runtime.lock``.
"""

from __future__ import annotations

import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def runtime_closure(dependencies: list[str]) -> set[str]:
    """Canonical names of every distribution that ``dependencies`` pull in, with the extras they ask for."""
    seen: set[tuple[str, str]] = set()
    pending = [(Requirement(text), "") for text in dependencies]
    while pending:
        requirement, extra = pending.pop()
        if requirement.marker is not None and not requirement.marker.evaluate({"extra": extra}):
            continue
        name = _canonical(requirement.name)
        for wanted in ("", *sorted(requirement.extras)):
            if (name, wanted) in seen:
                continue
            seen.add((name, wanted))
            pending.extend((Requirement(text), wanted) for text in metadata.requires(requirement.name) or [])
    return {name for name, _ in seen}


def main() -> int:
    root = Path(__file__).resolve().parents[1]
    lock = root / "requirements.lock"
    keep = runtime_closure(tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"])
    print("# Runtime subset of requirements.lock (scripts/runtime-lock.py): what the Docker image installs.")
    for line in lock.read_text().splitlines():
        if line and not line.startswith("#") and _canonical(line.split("==")[0]) in keep:
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
