"""The live 3-D view, driven as a viser client would: a real websocket on loopback speaking viser's
wire protocol (zstd-compressed msgpack + binary buffers out, msgpack in).

The test sees the forklift's parts, the scan and the map arrive, sees the forklift follow the robot
state, and clicks the ground twice in each GUI mode to set the initial pose and to send a goal.
"""

from __future__ import annotations

import math
import socket
import time

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from server_support import ADMIN, FAKE_TARGET, make_map, wait_until
from websockets.sync.client import connect

from robot.geometry import Pose2D
from robot.runtime.interface import SetInitialPose
from server.settings import Settings
from server.station import Station
from server.view3d import TwoClickPose, ground_point


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _resolve(value, buffers):
    if isinstance(value, dict):
        if "__binary_index" in value and "dtype" in value:
            return np.frombuffer(buffers[value["__binary_index"]], dtype=np.dtype(value["dtype"]))
        return {k: _resolve(v, buffers) for k, v in value.items()}
    if isinstance(value, list):
        return [_resolve(v, buffers) for v in value]
    return value


def decode_frame(raw: bytes) -> list[dict]:
    """One websocket frame of viser's server -> client stream to its message dicts."""
    n_inner = int.from_bytes(raw[0:8], "little")
    n_comp = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + n_comp], max_output_size=n_inner)
    doc = msgspec.msgpack.decode(inner)
    offset, buffers = 16 + n_comp, []
    for length in doc["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        buffers.append(raw[offset : offset + length])
        offset += length
    return [_resolve(m, buffers) for m in doc["messages"]]


class ViserClient:
    def __init__(self, port: int) -> None:
        self.ws = connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            open_timeout=10,
        )
        self.messages: list[dict] = []
        # like the browser, report a camera first: viser counts a client as connected from then on
        self.send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": (1.0, 0.0, 0.0, 0.0),
                "position": (5.0, 4.0, 12.0),
                "fov": 1.0,
                "near": 0.01,
                "far": 100.0,
                "image_height": 600,
                "image_width": 800,
                "look_at": (5.0, 4.0, 0.0),
                "up_direction": (0.0, 0.0, 1.0),
            }
        )

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                raw = self.ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            if isinstance(raw, bytes):
                self.messages.extend(decode_frame(raw))

    def pump_until(self, predicate, timeout: float = 10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.1)
            found = predicate(self.messages)
            if found:
                return found
        raise AssertionError("the 3-D view never sent the expected message")

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def gui_uuid(self, label: str) -> str:
        for m in self.messages:
            if (
                m["type"].startswith("Gui")
                and isinstance(m.get("props"), dict)
                and m["props"].get("label") == label
            ):
                return m["uuid"]
        raise AssertionError(f"no GUI element labelled {label!r}")

    def click_ground(self, x: float, y: float) -> None:
        # a camera 10 m above, looking at (x, y) from an angle
        origin = (x - 3.0, y - 4.0, 10.0)
        d = np.array([x - origin[0], y - origin[1], -origin[2]])
        d /= np.linalg.norm(d)
        self.send(
            {
                "type": "ScenePointerMessage",
                "event_type": "click",
                "ray_origin": origin,
                "ray_direction": tuple(float(v) for v in d),
                "screen_pos": [(0.5, 0.5)],
                "modifier": None,
            }
        )

    def close(self) -> None:
        self.ws.close()


def named(messages, type_, name):
    return [m for m in messages if m["type"] == type_ and m.get("name") == name]


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    d = tmp_path_factory.mktemp("viser")
    s = Settings(
        data_dir=d / "data",
        map=make_map(d),
        viser_port=free_port(),
        viser_rate_hz=20.0,
        admin_token=ADMIN,
        sim_speed=10.0,
        host="127.0.0.1",
    )
    st = Station(s, robot_target=FAKE_TARGET)
    st.start()
    st.supervisor.wait_for_state(timeout=60)
    yield st
    st.stop()


@pytest.fixture
def client(station):
    wait_until(lambda: station.view3d.frames_drawn > 0, what="first 3-D frame")
    c = ViserClient(station.settings.viser_port)
    yield c
    c.close()


def test_ground_point_and_two_click_pose():
    assert ground_point((1.0, 2.0, 10.0), (0.0, 0.0, -1.0)) == (1.0, 2.0)
    assert ground_point((0.0, 0.0, 10.0), (0.0, 0.0, 1.0)) is None  # looking up
    c = TwoClickPose()
    assert c.click(1.0, 1.0) is None
    p = c.click(1.0, 3.0)
    assert (p.x, p.y) == (1.0, 1.0) and p.yaw == pytest.approx(math.pi / 2)


def test_client_sees_forklift_scan_and_map(station, client):
    client.pump_until(lambda ms: named(ms, "PointCloudMessage", "/scan"))
    ms = client.messages
    for type_, name in (
        ("BoxMessage", "/forklift/chassis"),
        ("BoxMessage", "/forklift/forks/tine_0"),
        ("BoxMessage", "/forklift/forks/tine_1"),
        ("CylinderMessage", "/forklift/rear_wheel/tyre"),
        ("ImageMessage", "/map"),
        ("PointCloudMessage", "/particles"),
        ("FrameMessage", "/stations/bay_1"),
    ):
        assert named(ms, type_, name), f"{type_} {name} missing"
    chassis = named(ms, "BoxMessage", "/forklift/chassis")[-1]["props"]
    assert tuple(chassis["dimensions"]) == pytest.approx((0.95, 0.62, 0.35))
    # the scan points shown are the robot's scan points (the fake's: 1 m ahead and 1 m left)
    scan = named(ms, "PointCloudMessage", "/scan")[-1]["props"]["points"].reshape(-1, 3).astype(float)
    assert len(scan) == 2
    s = station.supervisor.latest()
    assert np.min(np.abs(scan[:, 0] - (s.pose.x + 1.0))) < 0.5


def test_forklift_follows_the_robot_pose(station, client):
    client.pump(0.3)
    station.supervisor.send(SetInitialPose(Pose2D(4.0, 3.0, 1.0)))

    def at_pose(ms):
        return [
            m
            for m in named(ms, "SetPositionMessage", "/forklift")
            if abs(m["position"][0] - 4.0) < 1e-3 and abs(m["position"][1] - 3.0) < 1e-3
        ]

    client.pump_until(at_pose)
    q = [m for m in named(client.messages, "SetOrientationMessage", "/forklift")][-1]["wxyz"]
    assert 2 * math.atan2(q[3], q[0]) == pytest.approx(1.0, abs=1e-3)


def test_clicks_set_the_initial_pose_only_with_an_operator_token(station, client):
    client.pump_until(lambda ms: any(m["type"] == "GuiDropdownMessage" for m in ms))
    mode, token = client.gui_uuid("Click mode"), client.gui_uuid("Operator token")
    client.send({"type": "GuiUpdateMessage", "uuid": mode, "updates": {"value": "Set initial pose"}})
    client.pump(0.2)
    before = station.supervisor.latest().pose
    client.click_ground(6.0, 4.0)
    client.click_ground(6.0, 6.0)  # heading +y
    client.pump(0.5)
    assert station.view3d.last_action == "refused"
    assert station.supervisor.latest().pose == before
    client.send({"type": "GuiUpdateMessage", "uuid": token, "updates": {"value": ADMIN}})
    client.pump(0.2)
    client.click_ground(6.0, 4.0)
    client.click_ground(6.0, 6.0)
    p = wait_until(
        lambda: (p := station.supervisor.latest().pose).x == pytest.approx(6.0, abs=1e-6) and p,
        what="pose from clicks",
    )
    assert p.y == pytest.approx(4.0, abs=1e-6) and p.yaw == pytest.approx(math.pi / 2, abs=1e-6)
    audit = station.store.query("select detail_json from audit where action = 'initial_pose'")
    assert any("3d-view" in a["detail_json"] for a in audit)


def test_clicks_send_a_goal_as_a_mission(station, client):
    client.pump_until(lambda ms: any(m["type"] == "GuiDropdownMessage" for m in ms))
    mode, token = client.gui_uuid("Click mode"), client.gui_uuid("Operator token")
    client.send({"type": "GuiUpdateMessage", "uuid": token, "updates": {"value": ADMIN}})
    client.send({"type": "GuiUpdateMessage", "uuid": mode, "updates": {"value": "Send goal"}})
    client.pump(0.2)
    n0 = len(station.missions.list())
    client.click_ground(3.0, 5.0)
    client.click_ground(4.0, 5.0)  # heading +x
    wait_until(lambda: len(station.missions.list()) == n0 + 1, what="goal mission queued")
    m = station.missions.list()[0]
    assert m["steps"][0]["goal"]["x"] == pytest.approx(3.0) and m["steps"][0]["goal"]["yaw"] == pytest.approx(
        0.0
    )
    wait_until(
        lambda: station.missions.get(m["id"])["status"] == "succeeded", timeout=30, what="goal reached"
    )
    assert station.supervisor.latest().pose.distance_to(Pose2D(3.0, 5.0)) < 0.05
