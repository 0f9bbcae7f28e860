"""Write ``constraints.txt``: the exact versions of every package the project installs, as found in
the current environment (the one the whole test suite just passed in).

Run after a green ``bash scripts/test.sh`` when dependencies change::

    python3 scripts/lock.py

``scripts/test.sh`` and the Dockerfile install with ``-c constraints.txt``, so a fresh machine gets
the versions CI passed with. Only the dependency closure of ``pyproject.toml`` (with the ``test``
and ``bench`` extras) is written, not whatever else happens to be installed.
"""

from __future__ import annotations

import importlib.metadata as metadata
import re
import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent
EXTRAS = ("test", "bench")


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def closure(roots: list[Requirement]) -> dict[str, str]:
    """Installed version of every package reachable from ``roots`` (markers evaluated here)."""
    versions: dict[str, str] = {}
    seen: set[tuple[str, frozenset[str]]] = set()
    todo = [(r, frozenset(r.extras)) for r in roots]
    while todo:
        req, extras = todo.pop()
        key = (canonical(req.name), extras)
        if key in seen:
            continue
        seen.add(key)
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            sys.exit(f"{req.name} is required but not installed: run bash scripts/test.sh first")
        versions[canonical(req.name)] = dist.version
        for spec in dist.requires or []:
            sub = Requirement(spec)
            wanted = sub.marker is None or any(sub.marker.evaluate({"extra": e}) for e in (extras or {""}))
            if wanted:
                todo.append((sub, frozenset(sub.extras)))
    return versions


def main() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    specs = list(project["dependencies"])
    for extra in EXTRAS:
        specs += project["optional-dependencies"][extra]
    versions = closure([Requirement(s) for s in specs])
    versions.pop(canonical(project["name"]), None)
    lines = ["# Versions the whole test suite passed with; written by scripts/lock.py, do not edit.\n"]
    lines += [f"{name}=={version}\n" for name, version in sorted(versions.items())]
    (ROOT / "constraints.txt").write_text("".join(lines))
    print(f"constraints.txt: {len(versions)} packages")


if __name__ == "__main__":
    main()
