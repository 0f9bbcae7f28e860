"""The evaluation suite: every scenario x planner x controller x sensor, N seeded trials each.

Results are written as the thesis' tables 6.3 to 6.7 are laid out (sensor, global planner,
local planner, positive attempts, collision, goal not reached), extended by timeout, accuracy
(final error against ground truth, localization RMSE, the estimate's error covariance as the
thesis' eq. 6.1 to 6.3) and timing (planning time, simulated duration, wall time) columns, as
JSON (every trial) and Markdown, plus one picture per scenario and combination. The report in
``docs/evaluation.md`` is generated here, beside the thesis' own figures (``robot.scenario.thesis``),
never typed by hand.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import platform
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from robot.scenario.scenario import Scenario, load_scenario
from robot.scenario.thesis import CONTROLLER_NAMES, PLANNER_NAMES, THESIS_COVARIANCES, THESIS_TABLES

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SUITE = REPO_ROOT / "maps" / "scenarios"
DEFAULT_DOC = REPO_ROOT / "docs" / "evaluation.md"
PLANNERS = ("navfn", "lattice")
SENSORS = ("laser", "depth")


def default_controllers() -> tuple[str, ...]:
    try:
        from robot.nav.controllers import available_controllers
    except ImportError:
        return ("dwa", "rpp")
    return tuple(sorted(available_controllers()))


@dataclass(frozen=True)
class Job:
    """One trial. ``scenario_path`` is relative to the repository when the scenario ships with it, so
    a worker on another machine finds it in its own installation; ``digest`` (of the scenario and its
    map files) lets the worker prove it runs the same files."""

    scenario_path: str
    planner: str
    controller: str
    sensor: str
    seed: int
    plot_path: str | None = None
    digest: str = ""


def scenario_file(path: str | Path) -> Path:
    """A job's scenario file on this machine (a relative path is inside this installation)."""
    p = Path(path)
    return p if p.is_absolute() else REPO_ROOT / p


def _job_path(path: Path) -> str:
    path = Path(path).resolve()
    try:
        return str(path.relative_to(REPO_ROOT.resolve()))
    except ValueError:
        return str(path)


def scenario_digest(path: str | Path) -> str:
    """sha256 over the scenario file and the map files it runs on (YAML, image, station side file)."""
    import hashlib

    import yaml

    p = scenario_file(path)
    sc = load_scenario(p)
    files = [p, sc.map_path]
    try:
        image = yaml.safe_load(sc.map_path.read_text()).get("image")
    except (OSError, yaml.YAMLError, AttributeError):
        image = None
    if isinstance(image, str):
        files.append(sc.map_path.parent / image)
    files.append(sc.map_path.with_suffix(".stations.yaml"))
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + b"\0")
        h.update(f.read_bytes() if f.is_file() else b"<missing>")
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """The installed forklift-station's version and a hash of the ``robot`` package's sources that
    this process imports: workers must report the same one as the process that sends the trials."""
    import hashlib
    from importlib import metadata

    import robot

    try:
        version = metadata.version("forklift-station")
    except metadata.PackageNotFoundError:
        version = "not-installed"
    root = Path(robot.__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return f"{version}+{h.hexdigest()[:12]}"


@lru_cache(maxsize=64)
def _cached_scenario(path: str, mtime_ns: int) -> Scenario:
    return load_scenario(path)


def _load_job_scenario(job: Job) -> Scenario:
    """Parsed once per worker process (a scenario is immutable), re-read if the file changed."""
    p = scenario_file(job.scenario_path)
    return _cached_scenario(str(p), p.stat().st_mtime_ns)


def _run_job(job: Job) -> dict[str, Any]:
    """Worker: one trial (in a pool process or a Dask worker); a crash of the stack is reported, not
    raised. A picture, if asked for, comes back as PNG bytes (``plot_png``): a remote worker's disk is
    not the caller's. Files that differ from the caller's are refused (ValueError), never run."""
    from robot.scenario.runner import run_trial

    if job.digest and scenario_digest(job.scenario_path) != job.digest:
        raise ValueError(f"{platform.node()}: the scenario {job.scenario_path} or its map differs from "
                         "the caller's (install the same forklift-station version on every worker)")
    scenario = _load_job_scenario(job)
    try:
        record = run_trial(scenario, planner=job.planner, controller=job.controller, sensor=job.sensor,
                           seed=job.seed)
    except Exception as exc:  # a bug in a part must show in the table, not kill the suite
        return {"scenario": scenario.name, "planner": job.planner, "controller": job.controller,
                "sensor": job.sensor, "seed": job.seed, "outcome": "error",
                "reason": f"{type(exc).__name__}: {exc}", "thesis": scenario.thesis,
                "code": code_fingerprint()}
    out = record.result.to_json()
    out["thesis"] = scenario.thesis
    out["code"] = code_fingerprint()
    if job.plot_path:
        import tempfile

        from robot.scenario.plots import plot_trial

        with tempfile.TemporaryDirectory() as tmp:
            png = Path(tmp) / "trial.png"
            plot_trial(record, png)
            out["plot_png"] = png.read_bytes()
        out["plot"] = job.plot_path
    return out


def _store_plot(result: dict[str, Any]) -> dict[str, Any]:
    """Write a trial's returned picture where the caller asked for it; the bytes leave the record."""
    png = result.pop("plot_png", None)
    if png is not None and result.get("plot"):
        Path(result["plot"]).parent.mkdir(parents=True, exist_ok=True)
        Path(result["plot"]).write_bytes(png)
    return result


def make_jobs(scenarios: Sequence[tuple[Path, Scenario]], planners: Iterable[str], controllers: Iterable[str],
              sensors: Iterable[str], trials: int, seed0: int, plot_dir: Path | None) -> list[Job]:
    jobs = []
    for path, sc in scenarios:
        ref, digest = _job_path(path), scenario_digest(path)
        for sensor in sensors:
            for planner in planners:
                for controller in controllers:
                    for k in range(trials):
                        plot = None
                        if plot_dir is not None and k == 0:
                            plot = str(plot_dir / f"{sc.name}__{sensor}_{planner}_{controller}.png")
                        jobs.append(Job(ref, planner, controller, sensor, seed0 + k, plot, digest))
    return jobs


def _config_key(scenario: str, sensor: str, planner: str, controller: str) -> tuple[str, str, str, str]:
    return (scenario, sensor, planner, controller)


def schedule_order(jobs: Sequence[Job], previous: Path | None = None) -> list[int]:
    """Indices of ``jobs``, the longest expected first, so no worker starts a long trial at the end
    while the others stand idle. Expected cost: the median wall time of the configuration in an
    earlier run's ``results.json`` (``previous``), else the scenario's time limit (the upper bound of
    its simulated time). Only the order of work depends on it, never a result."""
    known: dict[tuple[str, str, str, str], float] = {}
    if previous is not None and previous.is_file():
        try:
            for row in json.loads(previous.read_text()).get("rows", []):
                if row.get("wall_time_s_median"):
                    known[_config_key(row["scenario"], row["sensor"], row["planner"], row["controller"])] = \
                        float(row["wall_time_s_median"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            known = {}
    scenarios = {j.scenario_path: _load_job_scenario(j) for j in jobs}
    scale = float(np.median(list(known.values()))) if known else 1.0

    def cost(i: int) -> float:
        j = jobs[i]
        sc = scenarios[j.scenario_path]
        k = _config_key(sc.name, j.sensor, j.planner, j.controller)
        return known[k] if k in known else scale * sc.time_limit_s / 180.0

    return sorted(range(len(jobs)), key=lambda i: (-cost(i), i))


def sort_results(jobs: Sequence[Job], results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The results in the order of ``jobs`` (whatever order they finished in), without the workers'
    code fingerprints (checked by the caller)."""
    for r in results:
        r.pop("code", None)
    names = {j.scenario_path: _load_job_scenario(j).name for j in jobs}
    rank = {(names[j.scenario_path], j.planner, j.controller, j.sensor, j.seed): i
            for i, j in enumerate(jobs)}
    return sorted(results, key=lambda r: rank.get((r["scenario"], r["planner"], r["controller"], r["sensor"],
                                                    r["seed"]), len(rank)))


def run_jobs(jobs: list[Job], n_jobs: int = 1, progress: bool = True,
             order: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """Run every job (in ``n_jobs`` spawned worker processes when > 1, each kept for all the trials it
    takes, so the interpreter start and numba's cache load are paid once per worker), in ``order``
    (indices; default: as given), with a tqdm progress bar; the results come back in job order."""
    from tqdm import tqdm

    todo = [jobs[i] for i in (order if order is not None else range(len(jobs)))]
    bar = tqdm(total=len(jobs), unit="trial", disable=not progress, dynamic_ncols=True)
    results: list[dict[str, Any]] = []
    try:
        if n_jobs <= 1:
            for job in todo:
                results.append(_store_plot(_run_job(job)))
                bar.set_postfix_str(f"{job.planner}+{job.controller} {results[-1]['outcome']}", refresh=False)
                bar.update()
        else:
            with mp.get_context("spawn").Pool(min(n_jobs, len(todo))) as pool:
                for r in pool.imap_unordered(_run_job, todo):
                    results.append(_store_plot(r))
                    bar.update()
    finally:
        bar.close()
    return sort_results(jobs, results)


# --- aggregation ------------------------------------------------------------------------
def _finite(values: Iterable[Any]) -> list[float]:
    return [float(v) for v in values if v is not None and isinstance(v, int | float) and math.isfinite(v)]


def _median(values: Iterable[Any]) -> float | None:
    v = _finite(values)
    return float(np.median(v)) if v else None


def _mean(values: Iterable[Any]) -> float | None:
    v = _finite(values)
    return float(np.mean(v)) if v else None


def aggregate(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (scenario, sensor, planner, controller), in the order first seen."""
    groups: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["scenario"], r["sensor"], r["planner"], r["controller"]), []).append(r)
    rows = []
    for (scenario, sensor, planner, controller), rs in groups.items():
        ok = [r for r in rs if r["outcome"] == "succeeded"]
        covs = [np.asarray(r["error_covariance_m2"], dtype=float) for r in rs
                if r.get("error_covariance_m2") is not None
                and np.all(np.isfinite(np.asarray(r["error_covariance_m2"], dtype=float)))]
        # a zero entry is a manoeuvre of the navigator itself (back-up, fine positioning), not a plan
        plan_times = [t for r in rs for t in (r.get("plan_time_ms") or []) if t and t > 0]
        rows.append({
            "scenario": scenario, "thesis": rs[0].get("thesis", ""), "sensor": sensor, "planner": planner,
            "controller": controller, "trials": len(rs), "positive": len(ok),
            "collision": sum(r["outcome"] == "collision" for r in rs),
            "goal_not_reached": sum(r["outcome"] == "goal_not_reached" for r in rs),
            "timeout": sum(r["outcome"] == "timeout" for r in rs),
            "error": sum(r["outcome"] == "error" for r in rs),
            "success_rate": len(ok) / len(rs) if rs else 0.0,
            "final_error_xy_m_median_ok": _median(r.get("final_error_xy_m") for r in ok),
            "final_error_xy_m_max_ok": max(_finite(r.get("final_error_xy_m") for r in ok), default=None),
            "final_error_yaw_rad_median_ok": _median(r.get("final_error_yaw_rad") for r in ok),
            "localization_rmse_m_mean": _mean(r.get("localization_rmse_m") for r in rs),
            "error_covariance_m2_mean": np.mean(covs, axis=0).tolist() if covs else None,
            "plan_time_ms_median": _median(plan_times),
            "plan_time_ms_max": max(_finite(plan_times), default=None),
            "duration_s_median": _median(r.get("duration_s") for r in rs),
            "path_length_m_median": _median(r.get("path_length_m") for r in rs),
            "reversals_median": _median(r.get("reversals") for r in rs),
            "wall_time_s_median": _median(r.get("wall_time_s") for r in rs),
            "cpu_time_s_median": _median(r.get("cpu_time_s") for r in rs),
            "plot": next((r["plot"] for r in rs if r.get("plot")), None),
        })
    return rows


# --- markdown ---------------------------------------------------------------------------
def _f(v: Any, scale: float = 1.0, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale:.{digits}f}"


TABLE_HEAD = ("| Sensor | Global planner | Local planner | Positive attempts | Collision | Goal not reached "
              "| Timeout | Final error median / max [cm] | Final yaw error median [deg] "
              "| Localization RMSE [cm] "
              "| Plan time median / max [ms] | Duration median [s] | Gear changes median |")
TABLE_RULE = "|" + "---|" * 13


def _sensor_name(s: str) -> str:
    return {"laser": "Laser scanner (LMS100)", "depth": "Depth camera (Xtion)"}.get(s, s)


def markdown_rows(rows: list[dict[str, Any]]) -> list[str]:
    out = [TABLE_HEAD, TABLE_RULE]
    for r in rows:
        out.append(
            f"| {_sensor_name(r['sensor'])} | {r['planner']} | {r['controller']} "
            f"| {r['positive']}/{r['trials']} "
            f"| {r['collision']} | {r['goal_not_reached']} | {r['timeout']}"
            + (f" (+{r['error']} errors)" if r.get("error") else "")
            + f" | {_f(r['final_error_xy_m_median_ok'], 100)} / {_f(r['final_error_xy_m_max_ok'], 100)} "
            f"| {_f(r['final_error_yaw_rad_median_ok'], 180 / math.pi, 2)} "
            f"| {_f(r['localization_rmse_m_mean'], 100)} "
            f"| {_f(r['plan_time_ms_median'])} / {_f(r['plan_time_ms_max'])} "
            f"| {_f(r['duration_s_median'])} | {_f(r['reversals_median'], 1, 0)} |")
    return out


def thesis_rows(section: str) -> list[str]:
    if section not in THESIS_TABLES:
        return []
    name, rows = THESIS_TABLES[section]
    out = [f"The thesis' {name} (real robot, trials counted by an observer, no ground truth):", "",
           "| Sensor | Global planner | Local planner | Positive attempts | Collision | Goal not reached |",
           "|---|---|---|---|---|---|"]
    for t in rows:
        out.append(f"| {_sensor_name(t.sensor)} | {t.global_planner} | {t.local_planner} "
                   f"| {t.positive}/{t.trials} | {t.collision} | {t.goal_not_reached} |")
    return out


def _cov_text(c: Any) -> str:
    if c is None:
        return "-"
    a = np.asarray(c, dtype=float)
    return f"[[{a[0, 0]:.6f}, {a[0, 1]:.6f}], [{a[1, 0]:.6f}, {a[1, 1]:.6f}]]"


def covariance_rows(section: str, rows: list[dict[str, Any]]) -> list[str]:
    out = ["Covariance of the estimated (x, y) about the ground truth over a run (thesis eq. 6.1 to "
           "6.3; ours in m^2, mean over the trials):", "", "| Source | Configuration | Covariance |",
           "|---|---|---|"]
    for eq, conf, cov in THESIS_COVARIANCES.get(section, []):
        out.append(f"| thesis {eq} | {conf} | {_cov_text(cov)} |")
    for r in rows:
        out.append(f"| this project | {r['sensor']}, {r['planner']}, {r['controller']} "
                   f"| {_cov_text(r['error_covariance_m2_mean'])} |")
    return out


def render_markdown(results: list[dict[str, Any]], rows: list[dict[str, Any]], scenarios: list[Scenario],
                    meta: dict[str, Any], image_base: Path | None, doc_dir: Path) -> str:
    lines = [
        "# Evaluation: the thesis' experiments in simulation",
        "",
        "<!-- GENERATED by `forklift eval`; do not edit by hand. -->",
        "",
        f"Generated by `{meta['command']}` on {meta['date']} ({meta['machine']}); "
        + (f"{meta['trials_total']} trials." if meta.get("merged_from") else
           f"{meta['trials_total']} trials in {meta['wall_time_s'] / 60:.1f} min wall time with "
           f"{_workers_text(meta)}" + _cpu_text(meta) + ".")
        + (" Merged from the runs " + "; ".join(meta["merged_from"]) + "."
           if meta.get("merged_from") else ""),
        "",
        "Every trial runs the whole robot stack (simulated drives with slip and noise, simulated "
        "sensor, odometry, AMCL, global planner, local controller, navigator, collision monitor) "
        "headless on a stepped clock, and is judged by the simulator's ground truth: **collision** = the "
        "true footprint touched a wall or an obstacle; **goal not reached** = the navigator gave up, or "
        "claimed success while the true pose was outside the goal tolerance; **timeout** = the "
        "scenario's time limit ran out. Trials differ by seed (sensor noise, wheel slip, AMCL sampling, "
        "initial estimate drawn from the scenario's sigma). The thesis' numbers come from the real "
        "robot, counted by an observer without ground truth (tables 6.3 to 6.7), and from a Vicon "
        "system (eq. 6.1 to 6.3); they are quoted from the thesis (Kaltner 2015, chapter 6) beside "
        "ours. The thesis' SBPL-Lattice and Navfn correspond to `lattice` and `navfn`; its "
        "TrajectoryPlannerROS has no counterpart here, its DWA corresponds to `dwa`.",
        "",
        "How the configurations differ, and what they share: `navfn` plans for a circle of Nav2's "
        "radius for a polygon footprint (inscribed in the forklift's outline, half the chassis width, "
        "0.31 m; the safe 0.91 m circle closes the corridor lanes, as the thesis found) and leaves "
        "the turns to the controller; `lattice` plans with the forklift's footprint and kinematics. "
        "The controller named in a row follows the global plans; the navigator's own short "
        "manoeuvres (the escape move off an obstacle, fine positioning to the goal tolerance) are "
        "driven by the path tracker (`rpp`) in every row, and the same collision monitor guards "
        "every configuration.",
        "",
        "Planners: " + ", ".join(f"`{p}` ({PLANNER_NAMES.get(p, p)})" for p in meta["planners"])
        + ". Controllers: " + ", ".join(f"`{c}` ({CONTROLLER_NAMES.get(c, c)})" for c in meta["controllers"])
        + ". Sensors: " + ", ".join(meta["sensors"]) + ".",
        "",
        "## Summary",
        "",
        "| Scenario | Thesis | Best configuration | Its success | Worst configuration | Its success |",
        "|---|---|---|---|---|---|",
    ]
    by_sc: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_sc.setdefault(r["scenario"], []).append(r)
    for sc in scenarios:
        rs = by_sc.get(sc.name, [])
        if not rs:
            continue
        best = max(rs, key=lambda r: (r["success_rate"], -(r["final_error_xy_m_median_ok"] or 9)))
        worst = min(rs, key=lambda r: r["success_rate"])
        lines.append(f"| {sc.name} | {sc.thesis} | {best['sensor']}, {best['planner']}, {best['controller']} "
                     f"| {best['positive']}/{best['trials']} | {worst['sensor']}, {worst['planner']}, "
                     f"{worst['controller']} | {worst['positive']}/{worst['trials']} |")
    for sc in scenarios:
        rs = by_sc.get(sc.name, [])
        if not rs:
            continue
        title = f"{sc.thesis} " if sc.thesis and sc.thesis[0].isdigit() else ""
        lines += ["", f"## {title}{sc.name}", "", sc.description + ".", "",
                  f"Scenario file: `{_rel(sc.source, REPO_ROOT)}`; map `{_rel(sc.map_path, REPO_ROOT)}`; "
                  f"time limit {sc.time_limit_s:g} s; goal tolerance "
                  + ", ".join(f"{g.xy_tolerance * 100:g} cm / {math.degrees(g.yaw_tolerance):.1f} deg"
                              for g in sc.goals) + ".", ""]
        lines += markdown_rows(rs)
        t = thesis_rows(sc.thesis)
        if t:
            lines += ["", *t]
        if sc.thesis in THESIS_COVARIANCES:
            lines += ["", *covariance_rows(sc.thesis, [r for r in rs if r["sensor"] == "laser"])]
        pics = [r for r in rs if r.get("plot")]
        if pics and image_base is not None:
            lines += ["", "Pictures (first seed of each configuration; red: ground truth, blue: AMCL "
                      "estimate, dashed: global plans, orange: obstacles not on the map):", ""]
            for r in pics:
                p = Path(r["plot"])
                lines.append(f"- [{r['sensor']}, {r['planner']}, {r['controller']}]"
                             f"({_rel(image_base / p.name, doc_dir)})")
    fails = [r for r in results if r["outcome"] != "succeeded"]
    if fails:
        lines += ["", "## Why trials failed", "", "| Scenario | Configuration | Seed | Outcome | Reason |",
                  "|---|---|---|---|---|"]
        for r in fails:
            reason = str(r.get("reason", "")).replace("|", "/")
            lines.append(f"| {r['scenario']} | {r['sensor']}, {r['planner']}, {r['controller']} "
                         f"| {r['seed']} | {r['outcome']} | {reason} |")
    lines.append("")
    return "\n".join(lines)


def _cpu_text(meta: dict[str, Any]) -> str:
    """The trials' CPU time (what the run costs whatever else the machine did) and the load."""
    cpu, n = meta.get("cpu_time_s"), meta.get("trials_total") or 0
    if not cpu or not n:
        return ""
    load = meta.get("load_average_1min_end")
    return (f" ({cpu / 60:.1f} CPU-min of trials, {cpu / n:.1f} s per trial"
            + (f"; load average {load:.1f} at the end" if load is not None else "") + ")")


def _workers_text(meta: dict[str, Any]) -> str:
    if meta.get("dask"):
        return "on a Dask cluster"
    return f"with {meta['jobs']} worker process(es)"


def _rel(p: Path | str | None, base: Path) -> str:
    if p is None:
        return "-"
    try:
        return os.path.relpath(Path(p).resolve(), base.resolve())
    except ValueError:
        return str(p)


def discover(suite: Path | str = DEFAULT_SUITE) -> list[tuple[Path, Scenario]]:
    suite = Path(suite)
    files = sorted(suite.glob("*.yaml")) if suite.is_dir() else [suite]
    if not files:
        raise ValueError(f"no scenario files in {suite}")
    return [(f, load_scenario(f)) for f in files]


def _copy_images(rows: list[dict[str, Any]], dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for r in rows:
        src = Path(r["plot"]) if r.get("plot") else None
        if src is not None and src.is_file() and src.resolve() != (dest / src.name).resolve():
            (dest / src.name).write_bytes(src.read_bytes())


def write_reports(results: list[dict[str, Any]], scenarios: list[Scenario], meta: dict[str, Any],
                  out_dir: Path, doc_path: Path | None) -> dict[str, Any]:
    """Aggregate ``results``; write ``out_dir/results.json``, ``out_dir/results.md`` and ``doc_path``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = aggregate(results)
    _copy_images(rows, out_dir / "images")
    data = {"meta": meta, "rows": rows, "trials": results,
            "thesis_tables": {k: {"table": v[0], "rows": [t.__dict__ for t in v[1]]}
                              for k, v in THESIS_TABLES.items()},
            "thesis_covariances": THESIS_COVARIANCES}
    (out_dir / "results.json").write_text(json.dumps(data, indent=1))
    (out_dir / "results.md").write_text(render_markdown(results, rows, scenarios, meta, out_dir / "images",
                                                        out_dir))
    if doc_path is not None:
        doc_path = Path(doc_path)
        doc_img = doc_path.parent / "evaluation"
        _copy_images(rows, doc_img)
        doc_path.write_text(render_markdown(results, rows, scenarios, meta, doc_img, doc_path.parent))
    return data


def merge_runs(run_dirs: Sequence[Path | str], *, out_dir: Path, doc_path: Path | None,
               suite: Path | str = DEFAULT_SUITE, command: str = "forklift eval --merge") -> dict[str, Any]:
    """Combine the trials of earlier ``forklift eval`` runs (e.g. seeds 0-4 and 5-9) into one report.

    A trial (scenario, configuration, seed) present in several runs is taken from the first.
    """
    if not run_dirs:
        raise ValueError("--merge needs at least one results directory")
    seen: set[tuple] = set()
    results: list[dict[str, Any]] = []
    metas = []
    for d in run_dirs:
        f = Path(d) / "results.json"
        if not f.is_file():
            raise ValueError(f"no results.json in {d}")
        data = json.loads(f.read_text())
        metas.append(data["meta"])
        for r in data["trials"]:
            key = (r["scenario"], r["sensor"], r["planner"], r["controller"], r["seed"])
            if key not in seen:
                seen.add(key)
                results.append(r)
    def order(r: dict[str, Any]) -> tuple:
        rank = {n: i for i, n in enumerate((*SENSORS, *PLANNERS))}
        return (r["scenario"], rank.get(r["sensor"], 99), rank.get(r["planner"], 99), r["controller"],
                r["seed"])

    results.sort(key=order)
    first = metas[0]
    counts: dict[tuple, int] = {}
    for r in results:
        k = (r["scenario"], r["sensor"], r["planner"], r["controller"])
        counts[k] = counts.get(k, 0) + 1
    def union(key: str) -> list[str]:  # in the order the runs name them
        return list(dict.fromkeys(name for m in metas for name in m.get(key, [])))

    meta = {**first, "command": command, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "planners": union("planners"), "controllers": union("controllers"), "sensors": union("sensors"),
            "trials_total": len(results), "trials_per_configuration": min(counts.values(), default=0),
            "wall_time_s": sum(m["wall_time_s"] for m in metas),
            "merged_from": [f"`{m['command']}` ({m['trials_total']} trials, {m['wall_time_s'] / 60:.1f} min "
                            f"wall time {_workers_text(m)})" for m in metas]}
    scenarios = [sc for _, sc in discover(suite)]
    return write_reports(results, scenarios, meta, Path(out_dir), doc_path)


def run_eval(*, trials: int, out_dir: Path, n_jobs: int = 1, suite: Path | str = DEFAULT_SUITE,
             planners: Sequence[str] = PLANNERS, controllers: Sequence[str] | None = None,
             sensors: Sequence[str] = SENSORS, seed0: int = 0, doc_path: Path | None = DEFAULT_DOC,
             command: str = "forklift eval", progress: bool = True,
             scenario_filter: Sequence[str] = (), dask: str | None = None) -> dict[str, Any]:
    """Run the suite (locally in ``n_jobs`` processes, or on the Dask cluster at ``dask``); write
    ``out_dir/results.json``, ``results.md`` and ``doc_path``; return the data."""
    if trials < 1:
        raise ValueError(f"--trials must be at least 1, got {trials}")
    controllers = tuple(controllers or default_controllers())
    scenarios = discover(suite)
    if scenario_filter:
        scenarios = [(p, s) for p, s in scenarios if s.name in scenario_filter or p.stem in scenario_filter]
        if not scenarios:
            raise ValueError(f"no scenario matches {list(scenario_filter)}")
    out_dir = Path(out_dir)
    img_dir = out_dir / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    jobs = make_jobs(scenarios, planners, controllers, sensors, trials, seed0, img_dir)
    order = schedule_order(jobs, out_dir / "results.json")
    t0 = time.perf_counter()
    if dask:
        from robot.scenario.cluster import run_jobs_dask

        results = run_jobs_dask(jobs, dask, progress, order)
    else:
        results = run_jobs(jobs, n_jobs, progress, order)
    wall = time.perf_counter() - t0
    meta = {"command": command, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": f"{platform.machine()}, {os.cpu_count()} CPU(s), Python {platform.python_version()}",
            "trials_total": len(results), "trials_per_configuration": trials, "wall_time_s": wall,
            "jobs": n_jobs, "dask": dask, "code": code_fingerprint(), "planners": list(planners),
            "controllers": list(controllers),
            "sensors": list(sensors),
            "cpu_time_s": sum(_finite(r.get("cpu_time_s") for r in results)),
            "load_average_1min_end": round(os.getloadavg()[0], 2)}
    data = write_reports(results, [s for _, s in scenarios], meta, out_dir, doc_path)
    return data
