"""benchmarks/bench_planners.py: cold plans really cold, any map from the command line, OMPL peers
at the asked radii with the same footprint checker."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from robot.mapfile import load_map
from robot.nav.collision import FootprintChecker
from robot.nav.costmap import Costmap
from robot.nav.planners import make_planner

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_planners", ROOT / "benchmarks" / "bench_planners.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_planners"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_cold_runs_recompute_the_goal_heuristic():
    bench = _bench()
    bundle = load_map(ROOT / "maps" / "test_room.yaml")
    cm = Costmap.from_bundle(bundle)
    s, g = bundle.station("start"), bundle.station("room_goal")
    lattice = make_planner("lattice")
    assert lattice.plan(s, g, cm, time_budget_s=10.0).ok
    prep = lattice.prepare(cm)
    cached = {k: v[0] for k, v in prep.heur_cache.items()}
    assert cached
    checker = FootprintChecker(cm.lethal_mask(), cm.resolution, cm.origin)
    out = bench.lattice_runs(lattice, cm, s, g, False, cold_runs=2, warm_runs=0, checker=checker)
    assert out["ok"] and len(out["cold"]) == 2 and not out["collides"]
    after = {k: v[0] for k, v in prep.heur_cache.items()}
    assert after.keys() == cached.keys()
    assert all(after[k] is not cached[k] for k in cached), "a cold plan reused the cached heuristic"
    out = bench.lattice_runs(lattice, cm, s, g, False, cold_runs=1, warm_runs=2, checker=checker)
    assert len(out["warm"]) == 2 and out["length"] > 0


def test_any_map_from_the_command_line_with_ompl_peers_at_both_radii(capsys):
    pytest.importorskip("ompl")
    bench = _bench()
    rc = bench.main(["--map", str(ROOT / "maps" / "test_room.yaml"), "--start", "start",
                     "--goal", "1.6,0.2,0.0", "--runs", "1", "--warm", "1", "--ompl-runs", "1",
                     "--ompl-cpu", "1.0", "--planners", "RRTConnect", "--radii", "0.6,0.3"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "start->(1.6,0.2,0.00)" in out
    rows = [ln.split() for ln in out.splitlines()]
    planners = [(r[0], r[1]) for r in rows if r and r[0] in ("RRTConnect", "BITstar")]
    assert planners == [("RRTConnect", "0.6"), ("RRTConnect", "0.3")]
    assert any("lattice" in r and "pivot" in r for r in rows)
    assert "COLLIDES" not in out


def test_bad_command_lines_are_refused():
    bench = _bench()
    with pytest.raises(SystemExit):
        bench.main(["--map", str(ROOT / "maps" / "test_room.yaml"), "--start", "1,2,x", "--goal", "start"])
    with pytest.raises(SystemExit):
        bench.main(["--map", str(ROOT / "maps" / "test_room.yaml"), "--start", "start", "--no-ompl"])
    with pytest.raises(SystemExit):
        bench.main(["--maps", "nowhere", "--no-ompl"])
