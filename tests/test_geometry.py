import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from robot.footprint import circumscribed_radius, footprint_outline, sample_footprint_points
from robot.geometry import Pose2D, integrate_arc, wrap_angle
from robot.grid import OccupancyGrid, points_in_polygon

angles = st.floats(-50.0, 50.0, allow_nan=False)
coords = st.floats(-100.0, 100.0, allow_nan=False)


@given(angles)
def test_wrap_angle_range(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@given(coords, coords, angles, coords, coords, angles)
def test_compose_inverse_round_trip(x, y, a, x2, y2, a2):
    p, q = Pose2D(x, y, a), Pose2D(x2, y2, a2)
    back = p.compose(q).relative_to(p)
    assert math.isclose(back.x, q.x, abs_tol=1e-6)
    assert math.isclose(back.y, q.y, abs_tol=1e-6)
    assert abs(wrap_angle(back.yaw - q.yaw)) < 1e-9


def test_integrate_arc_quarter_circle():
    end = integrate_arc(Pose2D(), v=math.pi / 2, w=math.pi / 2, dt=1.0)  # radius 1, quarter turn
    assert math.isclose(end.x, 1.0, abs_tol=1e-9)
    assert math.isclose(end.y, 1.0, abs_tol=1e-9)
    assert math.isclose(end.yaw, math.pi / 2, abs_tol=1e-9)


def test_footprint_figures():
    assert 0.89 < circumscribed_radius() < 0.92  # the thesis' ~0.91 m
    outline = footprint_outline()
    pts = sample_footprint_points()
    assert points_in_polygon(pts + np.array([[1e-6, 1e-6]]) * np.sign(-pts), outline).mean() > 0.95
    assert not points_in_polygon(np.array([[0.4, 0.0]]), outline)[0]  # between the tines


def test_grid_rotated_origin_round_trip():
    g = OccupancyGrid.empty(2.0, 1.0, 0.1, origin=Pose2D(1.0, -2.0, 0.5))
    col, row = np.array([3, 19]), np.array([7, 0])
    x, y = g.cell_to_world(col, row)
    c2, r2 = g.world_to_cell(x, y)
    assert list(c2) == [3, 19] and list(r2) == [7, 0]
