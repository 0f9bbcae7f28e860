"""The live 3-D view (viser) on its own port: map, forklift, scan, particles, paths, goals, stations.

A thread redraws the scene from the supervisor's latest ``RobotState`` at ``rate_hz`` (10 Hz by
default): the forklift's frame follows the pose estimate, the forks sit at the lift height, the
rear wheel turns with the steering angle; scan and particles are point clouds in the map frame.

Clicking the ground sets the initial pose or sends a goal (mode switch in the panel): the first
click gives the position, the second the heading (from the first point toward the second). The
view has no login of its own: a browser signs in by opening the one-time link the console gets
from ``POST /api/view3d/link`` (``server.view3d_auth``). Each browser gets its own panel (viser's
per-client GUI) bound to the principal its ticket named; a browser without a valid ticket sees
the scene but cannot set poses or goals. Poses go through ``server.robot_service`` (the REST
rules), goals through ``server.mission_service.submit_steps``; both are audited under the principal.
"""

from __future__ import annotations

import html
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from robot.geometry import Pose2D
from robot.navstate import NavState
from robot.params import DEFAULT_PARAMS
from robot.runtime.interface import RobotState
from server import robot_service
from server.auth import Principal
from server.view3d_auth import TicketBook, client_request_path, ticket_from_path

if TYPE_CHECKING:
    from robot.grid import OccupancyGrid
    from server.station import Station

log = logging.getLogger("forklift.view3d")

MODES = ("Look around", "Set initial pose", "Send goal")
CHASSIS_H = 0.35
WHEEL_W = 0.06


def yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def ground_point(
    origin: tuple[float, float, float], direction: tuple[float, float, float]
) -> tuple[float, float] | None:
    """Where a view ray meets the floor z = 0 (None if it points away from it)."""
    oz, dz = origin[2], direction[2]
    if abs(dz) < 1e-9:
        return None
    t = -oz / dz
    if t <= 0:
        return None
    return (origin[0] + t * direction[0], origin[1] + t * direction[1])


class TwoClickPose:
    """First click: position; second click: heading toward it. Returns the pose on the second."""

    def __init__(self) -> None:
        self.first: tuple[float, float] | None = None

    def reset(self) -> None:
        self.first = None

    def click(self, x: float, y: float) -> Pose2D | None:
        if self.first is None:
            self.first = (x, y)
            return None
        x0, y0 = self.first
        self.first = None
        if math.hypot(x - x0, y - y0) < 1e-6:
            return Pose2D(x0, y0, 0.0)
        return Pose2D(x0, y0, math.atan2(y - y0, x - x0))


def map_image(data: np.ndarray) -> np.ndarray:
    """RGB image of an occupancy grid, rows as in the grid (row 0 = lowest y): white free, dark
    occupied, grey unknown.

    No vertical flip: viser draws an image node like a camera image (its mesh is turned by pi
    about x, client/src/ThreeAssets.tsx ``ViserImage``), so image row 0 lies at the node's local
    -y edge, columns growing along +x; the grid's row 0 at the origin's side is exactly that.
    """
    d = data.astype(np.int16)
    grey = np.where(d < 0, 160, 255 - d * 215 // 100).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def map_node(grid: OccupancyGrid) -> dict[str, Any]:
    """The keyword arguments of ``scene.add_image`` that lay ``grid`` on the floor: centred on the
    map's rectangle, turned by the origin's yaw, one metre per metre."""
    w, h = grid.size_m
    c, s = math.cos(grid.origin.yaw), math.sin(grid.origin.yaw)
    cx = grid.origin.x + c * w / 2 - s * h / 2
    cy = grid.origin.y + s * w / 2 + c * h / 2
    return {
        "image": map_image(grid.data),
        "render_width": w,
        "render_height": h,
        "position": (cx, cy, 0.0),
        "wxyz": yaw_wxyz(grid.origin.yaw),
    }


@dataclass
class ClientSession:
    """One connected browser: who its ticket named (None: view only) and its own panel handles."""

    who: Principal | None
    status: Any
    mode: Any | None = None  # the click-mode dropdown, only for operators
    clicker: TwoClickPose = field(default_factory=TwoClickPose)
    last_action: str = ""


class View3D:
    def __init__(
        self, station: Station, host: str = "127.0.0.1", port: int = 8001, rate_hz: float = 10.0
    ) -> None:
        self.station = station
        self.host, self.port, self.rate_hz = host, port, rate_hz
        self.params = DEFAULT_PARAMS
        self.server: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._map_version: int | str | None = None  # the active map's version id, or mapping-<n>
        self.tickets = TicketBook()
        self.sessions: dict[int, ClientSession] = {}  # by viser client id
        self._sessions_lock = threading.Lock()
        self.frames_drawn = 0
        self.last_action: str = ""  # the last click action of any client (diagnostics, tests)

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        import viser

        self.server = viser.ViserServer(host=self.host, port=self.port, verbose=False)
        self.server.scene.set_up_direction("+z")
        self._build_static()
        self._build_gui()
        self._thread = threading.Thread(target=self._loop, name="view3d", daemon=True)
        self._thread.start()
        log.info("3-D view on http://%s:%s", self.host, self.port)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.server is not None:
            self.server.stop()

    # --- scene ----------------------------------------------------------------------------
    def _build_static(self) -> None:
        sc = self.server.scene
        p = self.params
        (x0, x1), (y0, y1) = p.chassis_x_m, p.chassis_y_m
        self.forklift = sc.add_frame("/forklift", show_axes=False)
        sc.add_box(
            "/forklift/chassis",
            color=(230, 150, 30),
            opacity=0.55,  # see-through, so the steered rear wheel underneath shows
            dimensions=(x1 - x0, y1 - y0, CHASSIS_H),
            position=((x0 + x1) / 2, (y0 + y1) / 2, CHASSIS_H / 2 + 0.05),
        )
        sc.add_box(
            "/forklift/mast",
            color=(60, 60, 60),
            dimensions=(0.06, y1 - y0, 1.2),
            position=(x1 - 0.03, 0.0, 0.65),
        )
        tx0, tx1 = p.tine_x_m
        self.forks = sc.add_frame("/forklift/forks", show_axes=False, position=(0.0, 0.0, 0.0))
        for i, yc in enumerate(p.tine_centres_y_m):
            sc.add_box(
                f"/forklift/forks/tine_{i}",
                color=(90, 90, 100),
                dimensions=(tx1 - tx0, p.tine_width_m, 0.04),
                position=((tx0 + tx1) / 2, yc, 0.02),
            )
        self.rear_wheel = sc.add_frame(
            "/forklift/rear_wheel", show_axes=False, position=(-p.wheelbase_m, 0.0, p.wheel_radius_m)
        )
        # the cylinder's axis is its local z; turn it to lie along the wheel's axle (local y)
        sc.add_cylinder(
            "/forklift/rear_wheel/tyre",
            radius=p.wheel_radius_m,
            height=WHEEL_W,
            color=(20, 20, 20),
            wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0),
        )
        sc.add_box(
            "/forklift/rear_wheel/marker",
            color=(250, 250, 250),
            dimensions=(0.2, 0.01, 0.01),
            position=(0.1, 0.0, p.wheel_radius_m + 0.01),
        )
        self.truth = sc.add_box(
            "/sim_truth",
            color=(0, 200, 255),
            dimensions=(x1 - x0, y1 - y0, 0.02),
            wireframe=True,
            visible=False,
        )
        self.goal = sc.add_frame("/goal", axes_length=0.4, axes_radius=0.02, visible=False)
        self._fleet_nodes: dict[str, Any] = {}  # serial -> the frame of another forklift
        self._own_label: Any = None

    def _draw_fleet(self) -> None:
        """Every other forklift on the broker (``server.fleet_service``): its chassis and tines in its
        colour at its reported pose, with its serial; the station's own forklift gets its serial."""
        svc = getattr(self.station, "fleet_service", None)
        if svc is None:
            return
        sc = self.server.scene
        p = self.params
        (x0, x1), (y0, y1) = p.chassis_x_m, p.chassis_y_m
        own = self.station.own_serial()
        if own and self._own_label is None:
            self._own_label = sc.add_label("/forklift/label", own, position=(0.0, 0.0, CHASSIS_H + 1.0))
        for serial, f in svc.snapshot().items():
            if serial == own or not f.get("pose"):
                continue
            node = self._fleet_nodes.get(serial)
            if node is None:
                colour = tuple(int(f["colour"][i:i + 2], 16) for i in (1, 3, 5))
                node = self._fleet_nodes[serial] = sc.add_frame(f"/fleet/{serial}", show_axes=False)
                sc.add_box(f"/fleet/{serial}/chassis", color=colour, opacity=0.7,
                           dimensions=(x1 - x0, y1 - y0, CHASSIS_H),
                           position=((x0 + x1) / 2, (y0 + y1) / 2, CHASSIS_H / 2 + 0.05))
                tx0, tx1 = p.tine_x_m
                for i, yc in enumerate(p.tine_centres_y_m):
                    sc.add_box(f"/fleet/{serial}/tine_{i}", color=colour,
                               dimensions=(tx1 - tx0, p.tine_width_m, 0.04),
                               position=((tx0 + tx1) / 2, yc, 0.02))
                sc.add_label(f"/fleet/{serial}/label", serial, position=(0.0, 0.0, CHASSIS_H + 1.0))
            pose = f["pose"]
            node.position = (pose["x"], pose["y"], 0.0)
            node.wxyz = yaw_wxyz(pose["yaw"])
            node.visible = f.get("connection") != "OFFLINE"

    def _build_gui(self) -> None:
        """The shared panel (title, robot status: nothing secret); each client's own part is
        added when it connects."""
        gui = self.server.gui
        gui.add_markdown("**forklift-station** live view")
        self.info = gui.add_markdown("")
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

        @self.server.scene.on_click()
        def _(event: Any) -> None:
            self._on_click(event.client_id, event.ray_origin, event.ray_direction)

    def _on_connect(self, client: Any) -> None:
        """Redeem the ticket in the client's WebSocket path and build its own panel."""
        who = self.tickets.redeem(ticket_from_path(client_request_path(self.server, client.client_id)))
        gui = client.gui
        if who is None:
            gui.add_markdown(
                "view only: open the 3-D view with the console's **3-D view** button "
                "to set poses or goals"
            )
        else:
            gui.add_markdown(f"signed in as {html.escape(who.name)} ({who.role})")  # viser renders HTML
            detail = {"client": client.client_id}
            self.station.store.audit(who.name, who.role, "view3d_signin", "view3d", detail)
        session = ClientSession(who, status=None)
        if who is not None and who.has("operator"):
            session.mode = gui.add_dropdown("Click mode", MODES, initial_value=MODES[0])

            @session.mode.on_update
            def _(_event: Any) -> None:
                session.clicker.reset()

            session.status = gui.add_markdown("click: position, second click: heading")
        else:
            session.status = gui.add_markdown("")
        with self._sessions_lock:
            self.sessions[client.client_id] = session
        if client.client_id not in self.server.get_clients():  # left while this ran: no stale session
            self._on_disconnect(client)

    def _on_disconnect(self, client: Any) -> None:
        with self._sessions_lock:
            self.sessions.pop(client.client_id, None)

    def _current_principal(self, who: Principal) -> Principal | None:
        """``who`` as the token table says now (None once revoked): a session outlives no revocation
        and follows a role change."""
        rows = self.station.store.query(
            "select id, name, role from tokens where id = ? and revoked_at is null", [who.token_id]
        )
        return Principal(int(rows[0]["id"]), rows[0]["name"], rows[0]["role"]) if rows else None

    def _refuse(self, session: ClientSession, why: str) -> None:
        session.status.content = f"refused: {why}"
        session.last_action = self.last_action = "refused"

    def _on_click(
        self, client_id: int, origin: tuple[float, float, float], direction: tuple[float, float, float]
    ) -> None:
        with self._sessions_lock:
            session = self.sessions.get(client_id)
        if session is None:
            return
        if session.mode is None:
            self._refuse(session, "this view is view only: open it from the console as an operator")
            return
        mode = session.mode.value
        if mode == MODES[0]:
            return
        pt = ground_point(origin, direction)
        if pt is None:
            return
        pose = session.clicker.click(*pt)
        if pose is None:
            session.status.content = (
                f"{mode}: position ({pt[0]:.2f}, {pt[1]:.2f}); click again for the heading"
            )
            return
        who = self._current_principal(session.who) if session.who is not None else None
        if who is None or not who.has("operator"):
            self._refuse(session, "the operator token of this view was revoked or lost its role")
            return
        try:
            if mode == MODES[1]:
                robot_service.set_initial_pose(self.station, who, pose, via="3d-view")
                action = f"initial pose {pose.x:.2f} {pose.y:.2f} {pose.yaw:.2f}"
            else:
                from server.mission_service import submit_steps

                m = submit_steps(
                    self.station, who, [{"type": "navigate", "pose": pose.as_dict()}], name="3d goal"
                )
                action = f"goal mission {m['id']}"
            session.last_action = self.last_action = action
            session.status.content = f"sent: {action}"
        except Exception as exc:  # refusals, HTTPException, RobotUnavailable: show, don't crash the view
            self._refuse(session, str(getattr(exc, "detail", exc)))

    def _draw_map(self) -> None:
        live = self.station.mapping.live_grid()
        if live is not None:  # mapping: the map being built, redrawn as it grows (about 1 Hz)
            key = f"mapping-{live[0]}"
            if key != self._map_version:
                self._map_version = key
                self.server.scene.add_image("/map", format="png", **map_node(live[1]))
            return
        active = self.station.maps.active()
        if active is None:
            return
        row, bundle = active
        if row["id"] == self._map_version:
            return
        self._map_version = row["id"]
        node = map_node(bundle.grid)
        w, h = node["render_width"], node["render_height"]
        cx, cy, _ = node["position"]
        sc = self.server.scene
        cam = self.server.initial_camera
        cam.look_at = (cx, cy, 0.0)
        cam.position = (cx, cy - 0.6 * max(w, h), 0.5 * max(w, h))
        sc.add_image("/map", format="png", **node)
        for name, p in bundle.stations.items():
            sc.add_frame(
                f"/stations/{name}",
                axes_length=0.3,
                axes_radius=0.015,
                position=(p.x, p.y, 0.01),
                wxyz=yaw_wxyz(p.yaw),
            )
            sc.add_label(f"/stations/{name}/label", name, position=(0.0, 0.0, 0.3))
        for z in bundle.zones:
            poly = np.asarray(z.polygon, dtype=float)
            seg = np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)
            pts = np.concatenate([seg, np.full((len(seg), 2, 1), 0.02)], axis=2).astype(np.float32)
            color = (220, 30, 30) if z.kind == "keepout" else (240, 200, 0)
            sc.add_line_segments(f"/zones/{z.name or 'zone'}", pts, colors=color, thickness=0.03)

    def _draw_state(self, s: RobotState) -> None:
        sc = self.server.scene
        self.forklift.position = (s.pose.x, s.pose.y, 0.0)
        self.forklift.wxyz = yaw_wxyz(s.pose.yaw)
        self.forks.position = (0.0, 0.0, float(s.lift_height_m) + 0.02)
        self.rear_wheel.wxyz = yaw_wxyz(float(s.steering_rad))
        if s.sim_truth is not None:
            t = s.sim_truth
            x0, x1 = self.params.chassis_x_m
            off = Pose2D(t.x, t.y, t.yaw).compose(Pose2D((x0 + x1) / 2, 0.0, 0.0))
            self.truth.position = (off.x, off.y, 0.01)
            self.truth.wxyz = yaw_wxyz(t.yaw)
            self.truth.visible = True
        scan = s.scan_points if s.scan_points is not None else np.zeros((0, 2))
        pts = np.column_stack([scan, np.full(len(scan), 0.15)]).astype(np.float32)
        sc.add_point_cloud("/scan", pts, colors=(255, 30, 30), point_size=0.03)
        parts = s.particles if s.particles is not None else np.zeros((0, 3))
        ppts = np.column_stack([parts[:, :2], np.full(len(parts), 0.03)]).astype(np.float32)
        sc.add_point_cloud("/particles", ppts, colors=(40, 120, 255), point_size=0.03)
        for name, path, color in (
            ("/global_path", s.global_path, (0, 180, 0)),
            ("/local_path", s.local_path, (255, 0, 255)),
        ):
            if path is not None and len(path) >= 2:
                xy = np.asarray(path, dtype=float)[:, :2]
                seg = np.stack([xy[:-1], xy[1:]], axis=1)
                segs = np.concatenate([seg, np.full((len(seg), 2, 1), 0.05)], axis=2).astype(np.float32)
                sc.add_line_segments(name, segs, colors=color, thickness=0.03)
            else:
                sc.add_line_segments(name, np.zeros((0, 2, 3), np.float32), colors=color)
        if s.goal is not None:
            self.goal.position = (s.goal.x, s.goal.y, 0.02)
            self.goal.wxyz = yaw_wxyz(s.goal.yaw)
            self.goal.visible = s.nav_state != NavState.IDLE
        else:
            self.goal.visible = False
        self.info.content = (
            f"nav: {s.nav_state} | localized: {s.localized} ({s.localization_score:.2f}) | "
            f"v {s.v:.2f} m/s | lift {s.lift_height_m:.2f} m | e-stop {s.estop}"
        )

    def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        last_stamp = None
        next_t = time.monotonic()
        while True:
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell far behind (machine busy): do not try to catch up
                next_t, delay = time.monotonic(), 0.0
            if self._stop.wait(max(delay, 0.0)):
                return
            try:
                self._draw_map()
                self._draw_fleet()
                s = self.station.supervisor.latest()
                if s is not None and s.stamp != last_stamp:
                    last_stamp = s.stamp
                    with self.server.atomic():
                        self._draw_state(s)
                    self.frames_drawn += 1
            except Exception:
                log.exception("3-D view update failed")
