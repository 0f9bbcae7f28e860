"""The layers the architecture promises, checked on the code itself.

``robot`` never imports ``server`` (the robot process runs without the server, e.g. on the
forklift's own computer); ``robot/nav`` (the algorithms) never imports the simulator, the scenario
runner or the runtime, so the same navigation runs on hardware and is testable alone. Checked two
ways: statically over every ``import`` statement (including ones inside functions), and by
importing every module in a fresh interpreter and looking at what got loaded.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {
    "robot": ("server",),
    "robot.nav": ("server", "robot.sim", "robot.scenario", "robot.runtime"),
}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules_under(package: str) -> list[Path]:
    return sorted((ROOT / package.replace(".", "/")).rglob("*.py"))


def imported_names(source: str, package: str) -> set[str]:
    """Every module an ``import`` / ``from ... import`` in ``source`` names, relative ones resolved
    against ``package`` (the package the file is in)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                names.add(".".join([*base, node.module] if node.module else base))
            elif node.module:
                names.add(node.module)
    return names


def violates(name: str, forbidden: tuple[str, ...]) -> bool:
    return any(name == f or name.startswith(f + ".") for f in forbidden)


def test_no_import_statement_crosses_a_layer() -> None:
    offences = []
    for package, forbidden in FORBIDDEN.items():
        for path in modules_under(package):
            name = module_name(path)
            package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
            offences += [f"{name} imports {n}" for n in sorted(imported_names(path.read_text(), package))
                         if violates(n, forbidden)]
    assert not offences, "\n".join(offences)


def test_the_static_check_sees_relative_and_function_level_imports() -> None:
    source = "def f():\n    from ..sim import world\n    from . import costmap\n    import server.app\n"
    names = imported_names(source, "robot.nav")
    assert {"robot.sim", "robot.nav", "server.app"} <= names


@pytest.mark.integration  # one Python subprocess per package
def test_importing_every_module_loads_no_forbidden_layer() -> None:
    for package, forbidden in FORBIDDEN.items():
        modules = [module_name(p) for p in modules_under(package)]
        probe = (
            "import importlib, json, sys\n"
            f"for m in {modules!r}:\n    importlib.import_module(m)\n"
            "print(json.dumps(sorted(sys.modules)))\n"
        )
        out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                             timeout=120, check=True).stdout
        loaded = json.loads(out.strip().splitlines()[-1])
        assert not [m for m in loaded if violates(m, forbidden)], f"{package} loads {forbidden}"
