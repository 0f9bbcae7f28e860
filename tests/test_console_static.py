"""The console's static files: nothing fetched from outside, imports that resolve, and the robot
figures the map draws (footprint) equal to robot/params.py, the figures everything else uses."""

from __future__ import annotations

import re
from pathlib import Path

from robot.params import DEFAULT_PARAMS

WEB = Path(__file__).resolve().parents[1] / "web"
FILES = sorted(p for p in WEB.rglob("*") if p.suffix in (".html", ".js", ".css"))


def test_no_external_resources():
    pattern = re.compile(r"""(https?:)?//[a-z0-9.-]+\.[a-z]{2,}|@import|url\(\s*['"]?https?:""", re.I)
    offenders = []
    for p in FILES:
        for i, line in enumerate(p.read_text().splitlines(), 1):
            if pattern.search(line) and "location." not in line:
                offenders.append(f"{p.relative_to(WEB)}:{i}: {line.strip()}")
    assert not offenders, "the console must not fetch anything from outside:\n" + "\n".join(offenders)


def test_module_imports_resolve():
    assert FILES, "web/ is empty"
    imp = re.compile(r"""^\s*import\s+(?:[^'"]+\s+from\s+)?["']([^"']+)["'];?""", re.M)
    missing = []
    for p in (f for f in FILES if f.suffix == ".js"):
        for spec in imp.findall(p.read_text()):
            assert spec.startswith("."), f"{p.name}: bare import {spec!r} needs a build step"
            if not (p.parent / spec).resolve().is_file():
                missing.append(f"{p.relative_to(WEB)} imports {spec}")
    html = (WEB / "index.html").read_text()
    for ref in re.findall(r"""(?:src|href)="([^"#:]+)\"""", html):
        if not (WEB / ref).is_file():
            missing.append(f"index.html refers to {ref}")
    assert not missing, missing


def _js_array(text: str, key: str) -> list[float]:
    m = re.search(rf"{key}:\s*\[([^\]]+)\]", text)
    assert m, f"footprint.js has no {key}"
    return [float(x) for x in m.group(1).split(",")]


def _js_number(text: str, key: str) -> float:
    m = re.search(rf"{key}:\s*([-0-9.]+)", text)
    assert m, f"footprint.js has no {key}"
    return float(m.group(1))


def test_footprint_figures_match_robot_params():
    js = (WEB / "js" / "footprint.js").read_text()
    p = DEFAULT_PARAMS
    assert _js_array(js, "chassis_x_m") == list(p.chassis_x_m)
    assert _js_array(js, "chassis_y_m") == list(p.chassis_y_m)
    assert _js_array(js, "tine_x_m") == list(p.tine_x_m)
    assert sorted(_js_array(js, "tine_centres_y_m")) == sorted(p.tine_centres_y_m)
    assert _js_number(js, "tine_width_m") == p.tine_width_m
    assert _js_number(js, "wheelbase_m") == p.wheelbase_m
    assert _js_number(js, "laser_x_m") == p.laser_x_m
