"""The test-only fake robot (tests/fake_robot.py) held to the real robot's contract.

The server's tests run against the fake where the real stack adds only run time, so whatever the
fake reports must be something the real robot process reports too: the same ``RobotState`` fields
filled with values of the same kinds, and only error codes (at their levels) that the real robot
emits. The real side is ``run_robot_process`` itself (simulated forklift, as fast as possible, plain
queues in this process); its codes are read from the source of ``robot`` (every code given to
``record_error``, ``RobotError`` and ``CommandRefused``), so a code added to either side is checked.
"""

from __future__ import annotations

import ast
import dataclasses
import queue
import threading
from pathlib import Path

import fake_robot
import numpy as np
import pytest

from robot.geometry import Pose2D
from robot.runtime import interface as ri
from robot.runtime.config import RuntimeConfig
from robot.runtime.process import Shutdown, run_robot_process
from tests.test_stack import START, make_room

ROOT = Path(__file__).resolve().parent.parent
LEVELS = {"warning", "fatal"}
# The fake's own marker, never the real robot's: a warning naming the map the fake runs with, so the
# server tests see which map it loaded (and have a warning open since the start to compare with).
FAKE_ONLY_CODES = {"fake_map"}
# What the fake fills where the simulated forklift has nothing yet: the battery (VDA 5050's
# batteryState; the real robot reports it from hardware, the simulator has no battery model).
FAKE_ONLY_FIELDS = {"battery_charge"}
# Filled only at some moments (while navigating; once a speed-up was measured).
SOMETIMES = {"goal", "global_path", "local_path", "sim_speedup_actual"}


def _constants(trees: list[ast.Module]) -> dict[str, str]:
    """Module-level ``NAME = "text"`` assignments (codes kept as named constants)."""
    out = {}
    for tree in trees:
        for node in tree.body:
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant) and isinstance(
                node.value.value, str
            ):
                out.update({t.id: node.value.value for t in node.targets if isinstance(t, ast.Name)})
    return out


def _text(node: ast.AST, consts: dict[str, str]) -> set[str] | None:
    """The strings an argument can be: a literal, a named constant, ``a if c else b``, or
    ``getattr(x, "code", default)`` (the default); None when it cannot be read off the source."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return {node.value}
    if isinstance(node, ast.Name) and node.id in consts:
        return {consts[node.id]}
    if isinstance(node, ast.IfExp):
        a, b = _text(node.body, consts), _text(node.orelse, consts)
        return None if a is None or b is None else a | b
    if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "getattr" and len(node.args) == 3:
        return _text(node.args[2], consts)
    return None


def emitted_codes(paths: list[Path]) -> dict[str, set[str]]:
    """code -> levels of every error the source in ``paths`` creates (``RobotError(code, msg,
    level)``, ``record_error(code, msg, level)``; ``CommandRefused(code, msg)`` is reported as a
    warning by the robot process, as is a level left at its default)."""
    trees = [ast.parse(p.read_text(), str(p)) for p in paths]
    consts = _constants(trees)
    codes: dict[str, set[str]] = {}
    for tree in trees:
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call) or not node.args:
                continue
            name = getattr(node.func, "attr", None) or getattr(node.func, "id", None)
            if name not in ("RobotError", "record_error", "CommandRefused"):
                continue
            code = _text(node.args[0], consts)
            if code is None and isinstance(node.args[0], ast.Name):
                continue  # a code passed on (``record_error`` itself): counted where it is made
            assert code is not None, f"{name} with a code not readable from the source: {ast.unparse(node)}"
            level_arg = node.args[2] if len(node.args) > 2 else next(
                (k.value for k in node.keywords if k.arg == "level"), None)
            default = level_arg is None or name == "CommandRefused"
            levels = {"warning"} if default else _text(level_arg, consts)
            assert levels is not None and levels <= LEVELS, f"unreadable level: {ast.unparse(node)}"
            for c in code:
                codes.setdefault(c, set()).update(levels)
    return codes


@pytest.fixture(scope="module")
def real_codes() -> dict[str, set[str]]:
    return emitted_codes(sorted((ROOT / "robot").rglob("*.py")))


def test_the_source_scan_finds_the_real_robots_codes(real_codes):
    """The scan itself: codes made in several ways are all found (a literal, a named constant, a
    level chosen by an expression, a refusal's code, the robot process's default)."""
    assert real_codes["cannot_localize"] == {"fatal"}  # CANNOT_LOCALIZE, a constant
    assert real_codes["drive_fault"] == {"warning", "fatal"}  # "warning" if quick stop else "fatal"
    assert real_codes["pack_refused"] == {"warning"}  # CommandRefused
    assert real_codes["command_refused"] == {"warning"}  # getattr(exc, "code", "command_refused")


def test_every_error_the_fake_reports_is_one_the_real_robot_reports(real_codes):
    fake = emitted_codes([Path(fake_robot.__file__)])
    assert fake, "no error found in the fake's source"
    for code, levels in fake.items():
        if code in FAKE_ONLY_CODES:
            assert code not in real_codes, f"{code} is the real robot's too: drop it from FAKE_ONLY_CODES"
            continue
        assert code in real_codes, f"the fake reports {code!r}, which the real robot never does"
        assert levels <= real_codes[code], f"{code}: fake levels {levels}, real {real_codes[code]}"


def _kind(value) -> tuple:
    """What a field's value is, as far as a consumer of the state sees it."""
    if value is None:
        return ("none",)
    if isinstance(value, np.ndarray):
        return ("array", value.ndim, value.shape[1:])
    if isinstance(value, (bool, np.bool_)):
        return ("bool",)
    if isinstance(value, (int, float)):
        return ("number",)
    if isinstance(value, list):
        return ("list", *sorted({type(v).__name__ for v in value}))
    return (type(value).__name__,)


def _config(room: Path) -> RuntimeConfig:
    return RuntimeConfig(str(room), sim=True, backend="direct", sim_speed=None, seed=2, start_pose=START)


def _real_states(room: Path, first: list, cycles: int) -> list[ri.RobotState]:
    """``run_robot_process`` in this thread (it installs a signal handler) on plain queues: the
    ``first`` commands, then ``cycles`` control cycles, then a shutdown."""
    from robot.runtime.stack import RobotStack

    commands, states = queue.Queue(), queue.Queue()
    for c in first:
        commands.put(c)
    step, n = RobotStack.step, [0]

    def counted_step(self):
        step(self)
        n[0] += 1
        if n[0] == cycles:
            commands.put(Shutdown())

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RobotStack, "step", counted_step)
        run_robot_process(_config(room), commands, states)
    return [states.get_nowait() for _ in range(states.qsize())]


def _fake_states(room: Path, first: list, count: int) -> list[ri.RobotState]:
    """The fake in a thread on plain queues: the ``first`` commands, ``count`` states, a shutdown."""
    commands, states = queue.Queue(), queue.Queue()
    for c in first:
        commands.put(c)
    thread = threading.Thread(target=fake_robot.run_fake_robot, args=(_config(room), commands, states),
                              daemon=True)
    thread.start()
    got = [states.get(timeout=30) for _ in range(count)]
    commands.put(Shutdown())
    thread.join(30)
    assert not thread.is_alive()
    return got


@pytest.fixture(scope="module")
def pair(tmp_path_factory):  # the real stack warms up (some seconds), the fake runs in real time
    """(real, fake): the last state of each after the same command (an e-stop) and 20 cycles."""
    room = make_room(tmp_path_factory.mktemp("contract"))
    return _real_states(room, [ri.EStop()], 20)[-1], _fake_states(room, [ri.EStop()], 20)[-1]


@pytest.mark.integration
def test_the_fake_fills_the_state_fields_as_the_real_robot_does(pair):
    """Field by field the same kind of value (number, flag, text, pose, array of the same width,
    list of the same items); a field the real robot fills the fake fills too, and the other way
    round, but for what is filled only at some moments and the fake's own battery."""
    real, fake = pair
    for f in dataclasses.fields(ri.RobotState):
        r, k = getattr(real, f.name), getattr(fake, f.name)
        if f.name in FAKE_ONLY_FIELDS:
            assert r is None, f"{f.name}: the real robot fills it now: drop it from FAKE_ONLY_FIELDS"
            continue
        if r is None or k is None:
            assert f.name in SOMETIMES or r is k, f"{f.name}: real {r!r}, fake {k!r}"
            continue
        assert _kind(k) == _kind(r), f"{f.name}: fake {_kind(k)}, real {_kind(r)}"
    assert isinstance(real.pose, Pose2D) and isinstance(fake.pose, Pose2D)
    assert fake.localization_level == real.localization_level  # "localized"


@pytest.mark.integration
def test_an_estop_is_reported_by_the_fake_as_by_the_real_robot(pair):
    """Both stand still, say ``estop``, and carry the same errors for it (the drives' quick stop)."""
    real, fake = pair
    assert real.estop and fake.estop
    assert real.drives_ok == fake.drives_ok

    def errors(s):
        return {(e.code, e.level) for e in s.errors if e.code not in FAKE_ONLY_CODES}

    assert errors(fake) == errors(real), (fake.errors, real.errors)
