"""The live 3-D view, driven as a viser client would: a real websocket on loopback speaking viser's
wire protocol (zstd-compressed msgpack + binary buffers out, msgpack in).

The test sees the forklift's parts, the scan and the map arrive, sees the forklift follow the robot
state, and clicks the ground twice in each GUI mode to set the initial pose and to send a goal. A
client signs in as the console does: ``POST /api/view3d/link`` (in-process httpx on the same
station) gives a one-time ticket in the WebSocket path; clients without one watch but cannot act,
and no client ever receives a token or another client's ticket.
"""

from __future__ import annotations

import io
import math
import socket
import time
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from PIL import Image
from server_support import ADMIN, FAKE_TARGET, SyncASGIClient, auth, make_map, wait_until
from websockets.sync.client import connect

from robot.geometry import Pose2D
from robot.mapfile import load_map
from robot.runtime.interface import SetInitialPose
from server.app import create_app
from server.mission_service import submit_steps
from server.settings import Settings
from server.station import Station
from server.view3d import TwoClickPose, ground_point, map_image, map_node
from server.view3d_auth import TicketBook, ticket_from_path

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]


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
    def __init__(self, port: int, path: str = "") -> None:
        self.ws = connect(
            f"ws://127.0.0.1:{port}{path}",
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

    def says(self, text: str):
        """The messages that carry ``text`` anywhere (a status line, a GUI value)."""
        return [m for m in self.messages if text in _strings(m)]


def _strings(value) -> str:
    if isinstance(value, dict):
        return " ".join(_strings(v) for v in value.values())
    if isinstance(value, list | tuple):
        return " ".join(_strings(v) for v in value)
    return value if isinstance(value, str) else ""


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


@pytest.fixture(scope="module")
def rest(station):
    c = SyncASGIClient(create_app(station, manage_station=False))
    yield c
    c.close()


def link_path(rest, token: str = ADMIN) -> str:
    """The WebSocket path of a console 3-D view link (what viser's page connects to)."""
    r = rest.post("/api/view3d/link", headers=auth(token))
    assert r.status_code == 200, r.text
    ws = parse_qs(urlparse(r.json()["url"]).query)["websocket"][0]
    return urlparse(ws).path


@pytest.fixture
def client(station):
    wait_until(lambda: station.view3d.frames_drawn > 0, what="first 3-D frame")
    c = ViserClient(station.settings.viser_port)
    yield c
    c.close()


@pytest.fixture
def operator_client(station, rest):
    """A 3-D view client signed in by a console link for the admin token (an operator and more)."""
    wait_until(lambda: station.view3d.frames_drawn > 0, what="first 3-D frame")
    c = ViserClient(station.settings.viser_port, link_path(rest))
    c.pump_until(lambda ms: any(m["type"] == "GuiDropdownMessage" for m in ms))
    yield c
    c.close()


def set_mode(client: ViserClient, mode: str) -> None:
    uuid = client.gui_uuid("Click mode")
    client.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": mode}})
    client.pump(0.2)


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


def test_clicks_set_the_initial_pose_when_signed_in_by_a_console_link(station, operator_client):
    client = operator_client
    set_mode(client, "Set initial pose")
    client.click_ground(6.0, 4.0)
    client.click_ground(6.0, 6.0)  # heading +y
    p = wait_until(
        lambda: (p := station.supervisor.latest().pose).x == pytest.approx(6.0, abs=1e-6) and p,
        what="pose from clicks",
    )
    assert p.y == pytest.approx(4.0, abs=1e-6) and p.yaw == pytest.approx(math.pi / 2, abs=1e-6)
    audit = station.store.query("select who, detail_json from audit where action = 'initial_pose'")
    assert any("3d-view" in a["detail_json"] and a["who"] == "admin (FORKLIFT_ADMIN_TOKEN)" for a in audit)


def test_clicks_send_a_goal_as_a_mission(station, operator_client):
    client = operator_client
    set_mode(client, "Send goal")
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


# --- finding 1: the 3-D view is signed in per client, never by a shared token field -----------------
def test_a_later_client_never_receives_the_token_and_cannot_set_poses(station, rest):
    wait_until(lambda: station.view3d.frames_drawn > 0, what="first 3-D frame")
    port = station.settings.viser_port
    a = ViserClient(port, link_path(rest))
    a.pump_until(lambda ms: any(m["type"].startswith("Gui") for m in ms))
    a.pump(0.5)
    # the operator types the token into every text field the panel offers (the old shared
    # "Operator token" field), then leaves
    for m in list(a.messages):
        if m["type"] == "GuiTextMessage":
            a.send({"type": "GuiUpdateMessage", "uuid": m["uuid"], "updates": {"value": ADMIN}})
    a.pump(0.3)
    a.close()
    b = ViserClient(port)  # a later visitor of the viser port, without a console link
    try:
        b.pump_until(lambda ms: any(m["type"] == "GuiMarkdownMessage" for m in ms))
        b.pump(0.5)
        assert not b.says(ADMIN), "a later client received the operator's token"
        # whatever controls it sees, it tries to set a pose with them
        for m in list(b.messages):
            if m["type"] == "GuiDropdownMessage":
                update = {"value": "Set initial pose"}
                b.send({"type": "GuiUpdateMessage", "uuid": m["uuid"], "updates": update})
        b.pump(0.2)
        station.view3d.last_action = ""
        n_audit = len(station.store.query("select id from audit where action = 'initial_pose'"))
        before = station.supervisor.latest().pose
        b.click_ground(7.0, 3.0)
        b.click_ground(7.0, 5.0)
        b.pump(0.5)
        assert station.view3d.last_action == "refused"
        assert station.supervisor.latest().pose == before
        assert len(station.store.query("select id from audit where action = 'initial_pose'")) == n_audit
        assert b.says("view only")
    finally:
        b.close()


def test_a_console_link_signs_in_one_client_once(station, rest):
    wait_until(lambda: station.view3d.frames_drawn > 0, what="first 3-D frame")
    port = station.settings.viser_port
    r = rest.post("/api/view3d/link", headers=auth())
    assert r.status_code == 200
    body = r.json()
    assert ADMIN not in r.text and body["expires_in_s"] <= 60
    page = urlparse(body["url"])
    ws = urlparse(parse_qs(page.query)["websocket"][0])
    assert page.port == port and ws.port == port and ws.scheme == "ws"
    ticket = ticket_from_path(ws.path)
    assert len(ticket) >= 32
    anonymous = SyncASGIClient(create_app(station, manage_station=False), token=None)
    try:
        assert anonymous.post("/api/view3d/link").status_code == 401
    finally:
        anonymous.close()
    first = ViserClient(port, ws.path)
    replay = None
    try:
        first.pump_until(lambda ms: any(m["type"] == "GuiDropdownMessage" for m in ms))
        assert first.says("signed in as admin (FORKLIFT_ADMIN_TOKEN)")
        replay = ViserClient(port, ws.path)  # the same link again: spent
        replay.pump_until(lambda ms: replay.says("view only"))
        assert not any(m["type"] == "GuiDropdownMessage" for m in replay.messages)
        assert not replay.says(ticket) and not first.says(ticket)
    finally:
        first.close()
        if replay is not None:
            replay.close()
    audit = station.store.query("select who from audit where action = 'view3d_signin'")
    assert audit and audit[-1]["who"] == "admin (FORKLIFT_ADMIN_TOKEN)"


def test_a_viewer_link_watches_but_cannot_act(station, rest):
    _, viewer_token = station.tokens.create("watcher", "viewer", "test")
    c = ViserClient(station.settings.viser_port, link_path(rest, viewer_token))
    try:
        c.pump_until(lambda ms: c.says("signed in as watcher (viewer)"))
        c.pump(0.3)
        assert not any(m["type"] == "GuiDropdownMessage" for m in c.messages)
    finally:
        c.close()


def test_a_revoked_token_stops_its_signed_in_3d_view(station, rest):
    tid, op_token = station.tokens.create("night shift", "operator", "test")
    c = ViserClient(station.settings.viser_port, link_path(rest, op_token))
    try:
        c.pump_until(lambda ms: any(m["type"] == "GuiDropdownMessage" for m in ms))
        set_mode(c, "Set initial pose")
        assert station.tokens.revoke(tid)
        before = station.supervisor.latest().pose
        c.click_ground(7.0, 3.0)
        c.click_ground(7.0, 5.0)
        c.pump_until(lambda ms: c.says("revoked"))
        assert station.supervisor.latest().pose == before
    finally:
        c.close()


def test_tickets_are_one_time_and_expire():
    now = [100.0]
    book = TicketBook(ttl_s=60.0, clock=lambda: now[0])
    from server.auth import Principal

    who = Principal(1, "op", "operator")
    t = book.issue(who)
    assert book.redeem(t) == who
    assert book.redeem(t) is None  # spent
    late = book.issue(who)
    now[0] += 60.5
    assert book.redeem(late) is None  # expired
    assert book.redeem("") is None and book.redeem("guessed") is None
    assert ticket_from_path(f"/ticket/{t}") == t and ticket_from_path("/") == ""


# --- finding 5: the initial pose obeys the same rules over REST and in the 3-D view ------------
@pytest.fixture
def running_mission(station):
    who = station.tokens.authenticate(ADMIN)
    m = submit_steps(station, who, [{"type": "wait", "seconds": 600.0}], name="hold")
    wait_until(lambda: station.missions.active_id == m["id"], what="mission running")
    yield m
    station.missions.cancel(m["id"])
    wait_until(lambda: station.missions.active_id is None, what="mission ended")


POSE_CASES = {  # case -> (x, y, REST status, what the refusal says)
    "outside_map": (12.0, 4.0, 422, "outside the active map"),
    "mission_running": (6.5, 4.5, 409, "is running"),
    "valid": (6.5, 4.5, 200, None),
}


@pytest.mark.parametrize("path", ["rest", "3d-view"])
@pytest.mark.parametrize("case", list(POSE_CASES))
def test_initial_pose_rules_are_the_same_over_rest_and_the_3d_view(station, rest, request, path, case):
    x, y, status, refusal = POSE_CASES[case]
    station.supervisor.send(SetInitialPose(Pose2D(3.0, 3.0, 0.0)))
    home = Pose2D(3.0, 3.0)
    wait_until(lambda: station.supervisor.latest().pose.distance_to(home) < 1e-6, what="reset pose")
    if case == "mission_running":
        request.getfixturevalue("running_mission")
    n_audit = len(station.store.query("select id from audit where action = 'initial_pose'"))
    if path == "rest":
        r = rest.post("/api/robot/initial-pose", json={"x": x, "y": y, "yaw": math.pi / 2})
        assert r.status_code == status, r.text
        if refusal:
            assert refusal in r.json()["detail"]
    else:
        c = ViserClient(station.settings.viser_port, link_path(rest))
        try:
            c.pump_until(lambda ms: any(m["type"] == "GuiDropdownMessage" for m in ms))
            set_mode(c, "Set initial pose")
            c.click_ground(x, y)
            c.click_ground(x, y + 2.0)  # heading +y
            c.pump_until(lambda ms: c.says(refusal) if refusal else c.says("sent: initial pose"))
        finally:
            c.close()
    audit = station.store.query("select who, detail_json from audit where action = 'initial_pose'")
    if refusal:
        time.sleep(0.3)  # a pose wrongly sent would reach the fake robot within its state period
        assert station.supervisor.latest().pose.distance_to(Pose2D(3.0, 3.0)) < 1e-6
        assert len(audit) == n_audit
    else:
        p = wait_until(
            lambda: (p := station.supervisor.latest().pose).distance_to(Pose2D(x, y)) < 1e-6 and p,
            what="pose set",
        )
        assert p.yaw == pytest.approx(math.pi / 2, abs=1e-6)
        assert len(audit) == n_audit + 1 and audit[-1]["who"] == "admin (FORKLIFT_ADMIN_TOKEN)"
        assert ("3d-view" in audit[-1]["detail_json"]) == (path == "3d-view")


@pytest.mark.parametrize("path", ["rest", "3d-view"])
def test_a_goal_outside_the_map_is_refused_over_rest_and_the_3d_view(station, rest, path):
    n0 = len(station.missions.list())
    if path == "rest":
        r = rest.post("/api/robot/goal", json={"pose": {"x": 12.0, "y": 4.0, "yaw": 0.0}})
        assert r.status_code == 422 and "outside the active map" in r.json()["detail"]
    else:
        c = ViserClient(station.settings.viser_port, link_path(rest))
        try:
            c.pump_until(lambda ms: any(m["type"] == "GuiDropdownMessage" for m in ms))
            set_mode(c, "Send goal")
            c.click_ground(12.0, 4.0)
            c.click_ground(13.0, 4.0)
            c.pump_until(lambda ms: c.says("outside the active map"))
        finally:
            c.close()
    assert len(station.missions.list()) == n0


# --- finding 15: the map lies under the stations, zones and scan, not mirrored -------------------
def viser_texel(node: dict, world_xy: tuple[float, float]) -> tuple[int, int] | None:
    """(row from the image's top, column) of the pixel viser draws at ``world_xy`` for an image node.

    Modelled on viser's client (client/src/ThreeAssets.tsx, ``ViserImage``): a three.js plane of
    render_width x render_height whose texture has row 0 at the plane's +y edge (TextureLoader's
    flipY), inside a mesh turned by pi about x (so that edge ends at the node's local -y), posed by
    the node's wxyz and position."""
    w, h = node["render_width"], node["render_height"]
    qw, qx, qy, qz = node["wxyz"]
    assert abs(qx) < 1e-12 and abs(qy) < 1e-12  # the map lies flat: a yaw only
    yaw = 2 * math.atan2(qz, qw)
    dx, dy = world_xy[0] - node["position"][0], world_xy[1] - node["position"][1]
    lx = math.cos(yaw) * dx + math.sin(yaw) * dy  # node frame
    ly = -math.sin(yaw) * dx + math.cos(yaw) * dy
    px, py = lx, -ly  # the mesh's rotation by pi about x
    rows, cols = node["image"].shape[:2]
    row = math.floor((0.5 - py / h) * rows)
    col = math.floor((px / w + 0.5) * cols)
    return (row, col) if 0 <= row < rows and 0 <= col < cols else None


def test_viser_image_node_model_matches_the_installed_viser():
    src = Path(viser.__file__).parent / "client" / "src" / "ThreeAssets.tsx"
    if not src.exists():
        pytest.skip("this viser install ships no client sources")
    text = src.read_text()
    body = text[text.index("export const ViserImage") :][:1500]
    assert "rotation={new THREE.Euler(Math.PI, 0.0, 0.0)}" in body
    assert "flipY" not in body  # three.js's default: image row 0 at the plane's +y edge


def test_3d_map_puts_an_occupied_cell_of_the_map_file_where_its_yaml_says():
    yaml_path = REPO / "maps" / "service_station.yaml"
    meta = yaml_path.read_text()
    res = float(next(ln for ln in meta.splitlines() if ln.startswith("resolution:")).split(":")[1])
    ox, oy, oyaw = (float(v) for v in meta.split("origin:")[1].split("[")[1].split("]")[0].split(","))
    assert oyaw == 0.0
    pixels = np.asarray(Image.open(REPO / "maps" / "service_station.pgm"))  # row 0: the file's top line
    n_rows = pixels.shape[0]
    occupied = pixels < 100  # negate 0: dark is occupied
    # a cell that is a wall in the file while its mirror image (top <-> bottom) is free floor
    rows, cols = np.nonzero(occupied & ~occupied[::-1])
    assert len(rows) > 0
    node = map_node(load_map(yaml_path).grid)
    dark = node["image"][..., 0] < 100
    for i, j in list(zip(rows, cols, strict=True))[:: max(1, len(rows) // 200)]:
        # map_server: the file's bottom-left pixel's outer corner sits at the origin
        world = (ox + (j + 0.5) * res, oy + (n_rows - i - 0.5) * res)
        texel = viser_texel(node, world)
        assert texel is not None and dark[texel], f"file pixel {(i, j)} at {world} drawn free at {texel}"


def test_3d_view_sends_the_map_node_it_computes(station, client):
    client.pump_until(lambda ms: named(ms, "ImageMessage", "/map"))
    props = named(client.messages, "ImageMessage", "/map")[-1]["props"]
    node = map_node(station.maps.active()[1].grid)
    assert props["render_width"] == pytest.approx(node["render_width"])
    assert props["render_height"] == pytest.approx(node["render_height"])
    sent = np.asarray(Image.open(io.BytesIO(bytes(props["_data"]))).convert("RGB"))
    assert np.array_equal(sent, map_image(station.maps.active()[1].grid.data))
    client.pump_until(lambda ms: named(ms, "SetPositionMessage", "/map"))
    position = named(client.messages, "SetPositionMessage", "/map")[-1]["position"]
    assert tuple(position) == pytest.approx(node["position"])
    turns = named(client.messages, "SetOrientationMessage", "/map")
    wxyz = turns[-1]["wxyz"] if turns else (1.0, 0.0, 0.0, 0.0)  # viser sends no identity turn
    assert tuple(wxyz) == pytest.approx(node["wxyz"])
