"""The thesis' own results, quoted as data so the evaluation report can print them beside ours.

Source: Kaltner, "Autonomous Navigation of a Mobile Forklift", master's thesis 2015, chapter 6
(``shared/reference/forklift-thesis.md``): tables 6.3 to 6.7 (real-robot trials counted by an
observer, no ground truth) and eq. 6.1 to 6.3 (covariance of the AMCL estimate's x, y about the
Vicon ground truth over one representative run; the thesis states centimetres, the magnitudes
suggest m^2, so they are quoted unchanged without a unit conversion).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ThesisRow:
    sensor: str  # "laser" | "depth" (the thesis' "Laser Scanner" | "Asus")
    global_planner: str  # as named in the thesis: "Navfn" | "SBPL-Lattice"
    local_planner: str  # "DWA" | "TPROS" (TrajectoryPlannerROS)
    positive: int
    collision: int
    goal_not_reached: int

    @property
    def trials(self) -> int:
        return self.positive + self.collision + self.goal_not_reached


def _rows(*rows: tuple[str, str, str, int, int, int]) -> tuple[ThesisRow, ...]:
    return tuple(ThesisRow(*r) for r in rows)


# thesis section -> (table name, rows)
THESIS_TABLES: dict[str, tuple[str, tuple[ThesisRow, ...]]] = {
    "6.2.1.1": ("Table 6.3", _rows(
        ("laser", "Navfn", "TPROS", 1, 6, 3),
        ("laser", "Navfn", "DWA", 1, 6, 3),
        ("laser", "SBPL-Lattice", "TPROS", 3, 7, 0),
        ("laser", "SBPL-Lattice", "DWA", 10, 0, 0),
        ("depth", "Navfn", "DWA", 1, 7, 2),
        ("depth", "SBPL-Lattice", "DWA", 2, 6, 2),
    )),
    "6.2.1.2": ("Table 6.4", _rows(
        ("laser", "Navfn", "DWA", 1, 4, 2),
        ("laser", "SBPL-Lattice", "TPROS", 2, 2, 3),
        ("laser", "SBPL-Lattice", "DWA", 6, 1, 1),
        ("depth", "Navfn", "DWA", 0, 3, 5),
        ("depth", "SBPL-Lattice", "DWA", 0, 0, 8),
    )),
    "6.2.1.3": ("Table 6.5", _rows(
        ("laser", "Navfn", "DWA", 1, 4, 2),
        ("laser", "SBPL-Lattice", "TPROS", 2, 2, 3),
        ("laser", "SBPL-Lattice", "DWA", 6, 1, 1),
        ("depth", "SBPL-Lattice", "DWA", 0, 0, 8),
    )),
    "6.2.1.4": ("Table 6.6", _rows(
        ("laser", "Navfn", "DWA", 2, 3, 2),
        ("laser", "SBPL-Lattice", "DWA", 7, 0, 1),
        ("depth", "SBPL-Lattice", "DWA", 0, 0, 8),
    )),
    "6.2.1.5": ("Table 6.7", _rows(
        ("laser", "Navfn", "DWA", 1, 6, 0),
        ("laser", "SBPL-Lattice", "DWA", 5, 1, 1),
    )),
}

# thesis section -> (equation, configuration, 2x2 covariance of the estimate about the truth)
THESIS_COVARIANCES: dict[str, list[tuple[str, str, tuple[tuple[float, float], tuple[float, float]]]]] = {
    "6.2.2.1": [
        ("eq. 6.1", "laser, SBPL-Lattice, DWA (test case 3)", ((0.006261, -0.002243), (-0.002243, 0.005128))),
        ("eq. 6.2", "laser, Navfn, DWA (test case 7)", ((0.007661, -0.004004), (-0.004004, 0.006905))),
    ],
    "6.2.2.2": [
        ("eq. 6.3", "laser, SBPL-Lattice, DWA with obstacles (test case 4)",
         ((0.019500, -0.001306), (-0.001306, 0.019194))),
    ],
}

# The thesis' "Navfn"/"SBPL-Lattice" are the roles our "navfn"/"lattice" planners take.
PLANNER_NAMES = {"navfn": "Navfn", "lattice": "SBPL-Lattice"}
CONTROLLER_NAMES = {"dwa": "DWA", "mppi": "MPPI", "rpp": "RPP"}
