"""Suite-wide collection order: files with ``slow`` tests first, then ``browser`` files, then
``integration`` ones, then the rest, each group in its usual order. With pytest-xdist's ``--dist
loadfile --no-loadscope-reorder`` (scripts/test.sh) files are handed to the workers in this order,
so the long ones start early and the many short ones fill the gaps at the end, instead of one long
file running alone after everything else."""

from __future__ import annotations

import pytest

import robot  # noqa: F401  (first: it points numba's cache at this code's version before numba loads)


def _weight(item: pytest.Item) -> int:
    if item.get_closest_marker("slow"):
        return 0
    if item.get_closest_marker("browser"):
        return 1
    if item.get_closest_marker("integration"):
        return 2
    return 3


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    first: dict[str, int] = {}
    for item in items:  # a file's weight is its heaviest test's
        path = str(item.path)
        first[path] = min(first.get(path, 3), _weight(item))
    order = {path: i for i, path in enumerate(dict.fromkeys(str(item.path) for item in items))}
    items.sort(key=lambda item: (first[str(item.path)], order[str(item.path)]))
