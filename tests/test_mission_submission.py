"""Mission submission checks every goal on the active map before anything is stored.

A goal the navigator would refuse (footprint on a wall or unmapped cells, inside or reaching into a
keep-out zone, outside the map) is a 422 naming the step (1-based, as the console numbers them)
and the reason, and leaves no mission row; REST and the 3-D view's path (``submit_steps``) judge
alike. The robot is the test-only fake (tests/fake_robot.py); the map is a real ROS map on disk
with a keep-out zone and an unmapped patch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from server_support import ADMIN, SyncASGIClient, fake_station, fake_station_settings, wait_until

from robot.geometry import Pose2D
from robot.grid import OCCUPIED, UNKNOWN, OccupancyGrid
from robot.mapfile import MapBundle, Zone, save_map
from server import mission_service
from server.app import create_app
from server.auth import Principal

pytestmark = pytest.mark.integration

CHARGER = [[7.0, 5.0], [9.0, 5.0], [9.0, 7.0], [7.0, 7.0]]  # keep-out zone 'charger'


def keepout_map(folder) -> str:
    """A 10 m x 8 m walled room, keep-out 'charger', an unmapped patch around (3, 6), stations."""
    grid = OccupancyGrid.empty(10.0, 8.0, 0.05)
    grid.data[:2, :] = OCCUPIED
    grid.data[-2:, :] = OCCUPIED
    grid.data[:, :2] = OCCUPIED
    grid.data[:, -2:] = OCCUPIED
    grid.data[110:130, 50:70] = UNKNOWN  # y 5.5..6.5, x 2.5..3.5
    bundle = MapBundle(
        grid=grid,
        name="zones",
        stations={
            "start": Pose2D(2.0, 2.0, 0.0),
            "bay_1": Pose2D(5.0, 2.0, 0.0),
            "bay_9": Pose2D(8.0, 6.0, 0.0),  # inside the charger keep-out
            "nose_in": Pose2D(6.5, 6.0, 0.0),  # base_link outside, fork tips (0.7 m ahead) inside
            "wall": Pose2D(0.6, 4.0, 0.0),  # the chassis (0.85 m behind base_link) in the wall
        },
        zones=[Zone(kind="keepout", polygon=np.asarray(CHARGER, dtype=float), name="charger")],
    )
    return str(save_map(bundle, folder / "zones.yaml"))


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    d = tmp_path_factory.mktemp("submission")
    with fake_station(**{**fake_station_settings(d), "map": keepout_map(d)}) as st:
        yield st


@pytest.fixture(scope="module")
def operator(station):
    app = create_app(station, manage_station=False)
    admin = SyncASGIClient(app, ADMIN)
    r = admin.post("/api/tokens", json={"name": "op", "role": "operator"})
    c = SyncASGIClient(app, r.json()["token"])
    yield c
    c.close()
    admin.close()


def rows(station) -> tuple[int, int]:
    q = station.store.query
    return q("select count(*) as n from missions")[0]["n"], q("select count(*) as n from mission_steps")[0][
        "n"
    ]


def refused(station, operator, steps: list[dict]) -> str:
    """POST the steps, expect 422 and no stored row; the message."""
    before = rows(station)
    r = operator.post("/api/missions", json={"steps": steps})
    assert r.status_code == 422, r.text
    assert rows(station) == before  # nothing stored
    return r.json()["detail"]


FIRST = {"type": "navigate", "station": "bay_1"}


def test_goal_inside_a_keep_out_is_refused_at_submission_naming_the_step(station, operator):
    detail = refused(station, operator, [FIRST, {"type": "navigate", "station": "bay_9"}])
    assert detail == "step 2 (navigate to bay_9): pose is inside keep-out zone 'charger'"
    detail = refused(station, operator, [{"type": "navigate", "pose": {"x": 8.5, "y": 5.5, "yaw": 1.0}}])
    assert detail.startswith("step 1 (navigate to pose (8.50, 5.50)): pose is inside keep-out zone 'charger'")


def test_footprint_reaching_into_a_keep_out_is_refused(station, operator):
    detail = refused(station, operator, [FIRST, FIRST, {"type": "dock", "station": "nose_in"}])
    assert (
        detail
        == "step 3 (dock to nose_in): the robot's footprint at this pose reaches into keep-out zone 'charger'"
    )
    # the heading matters: beside the zone, facing along it, the robot fits
    r = operator.post(
        "/api/missions",
        json={"steps": [{"type": "navigate", "pose": {"x": 6.0, "y": 6.0, "yaw": math.pi / 2}}]},
    )
    assert r.status_code == 201, r.text
    assert operator.post(f"/api/missions/{r.json()['id']}/cancel").status_code == 200


def test_goal_in_collision_is_refused_at_submission_naming_the_step(station, operator):
    detail = refused(station, operator, [FIRST, {"type": "navigate", "station": "wall"}])
    assert (
        detail
        == "step 2 (navigate to wall): the robot's footprint at this pose overlaps occupied cells of the map"
    )
    detail = refused(station, operator, [FIRST, {"type": "navigate", "pose": {"x": 3.0, "y": 6.0}}])
    assert (
        detail.startswith("step 2 (navigate to pose (3.00, 6.00)): ") and "unmapped (unknown) cells" in detail
    )


def test_goal_outside_the_map_is_refused_at_submission_naming_the_step(station, operator):
    detail = refused(station, operator, [FIRST, FIRST, {"type": "navigate", "pose": {"x": 15.0, "y": 1.0}}])
    assert detail.startswith(
        "step 3 (navigate to pose (15.00, 1.00)): pose (15.00, 1.00) lies outside the active map"
    )


def test_unknown_station_and_bad_fields_name_the_step_from_1(station, operator):
    detail = refused(station, operator, [FIRST, {"type": "navigate", "station": "nowhere"}])
    assert detail.startswith("step 2 (navigate to nowhere): the active map has no station 'nowhere'")
    detail = refused(station, operator, [FIRST, {"type": "lift", "height": 2.0}])
    assert detail.startswith("step 2 (lift): height: "), detail


def test_3d_view_path_judges_like_rest(station):
    """The 3-D view calls ``mission_service.submit_steps``, as REST does: same checks, same words."""
    who = Principal(0, "viewer-3d", "operator")
    before = rows(station)
    with pytest.raises(mission_service.InvalidMission) as exc:
        mission_service.submit_steps(
            station, who, [{"type": "navigate", "pose": {"x": 8.0, "y": 6.0, "yaw": 0.0}}]
        )
    assert str(exc.value) == "step 1 (navigate to pose (8.00, 6.00)): pose is inside keep-out zone 'charger'"
    with pytest.raises(mission_service.InvalidMission) as exc:
        mission_service.submit_steps(station, who, [FIRST, {"type": "lift"}])
    assert str(exc.value).startswith("step 2 (lift): height: ")
    assert rows(station) == before


def test_valid_goals_beside_the_zone_are_accepted_and_run(station, operator):
    r = operator.post(
        "/api/missions", json={"steps": [FIRST, {"type": "navigate", "pose": {"x": 6.0, "y": 4.0}}]}
    )
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    done = wait_until(
        lambda: (m := operator.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed") and m,
        what="mission end",
    )
    assert done["status"] == "succeeded", done


def test_step_timeout_reason_numbers_steps_from_1(station, operator):
    r = operator.post(
        "/api/missions",
        json={
            "steps": [
                {"type": "wait", "seconds": 0},
                {"type": "navigate", "station": "start", "timeout_s": 0.5},
            ]
        },
    )
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    done = wait_until(
        lambda: (m := operator.get(f"/api/missions/{mid}").json())["status"] in ("succeeded", "failed") and m,
        what="mission end",
    )
    assert done["status"] == "failed" and done["reason"].startswith("step 2 (navigate) timed out"), done
    run = operator.get(f"/api/runs/{done['run_id']}").json()
    assert [e["message"] for e in run["events"] if e["kind"] == "step"] == [
        "step 1: wait",
        "step 2: navigate",
    ]
