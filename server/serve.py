"""``forklift serve``: settings from file/env/flags, the station, and uvicorn in front of it."""

from __future__ import annotations

import argparse
import logging
import sys

from pydantic import ValidationError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="forklift serve", description="start the station server with the robot")
    p.add_argument("--config", help="YAML settings file (default: $FORKLIFT_SETTINGS_FILE)")
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument("--data-dir", dest="data_dir")
    p.add_argument("--map", help="ROS map YAML imported at first start (default maps/service_station.yaml)")
    p.add_argument("--sim-speed", dest="sim_speed", type=float,
                   help="simulated world at most N times real time (a stack that cannot keep up slows it)")
    p.add_argument(
        "--no-sim",
        dest="sim",
        action="store_const",
        const=False,
        help="real hardware: no simulated drives or world",
    )
    p.add_argument("--can-interface", dest="can_interface")
    p.add_argument("--can-channel", dest="can_channel")
    p.add_argument("--can-bitrate", dest="can_bitrate", type=int)
    p.add_argument("--backend", help="drive train: auto | direct | can (default: the runtime's)")
    p.add_argument("--planner")
    p.add_argument("--controller")
    p.add_argument("--viser-port", dest="viser_port", type=int, help="3-D view port (0: off)")
    p.add_argument("--calibration", help="calibration YAML from `forklift calibrate` "
                                         "(default: <data-dir>/robot_calibration.yaml if it exists)")
    p.add_argument("--log-level", dest="log_level")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from server.settings import load_settings

    overrides = {k: v for k, v in vars(args).items() if k != "config"}
    try:
        settings = load_settings(args.config, **overrides)
    except (ValidationError, ValueError) as exc:
        print(f"forklift serve: bad settings: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )

    import uvicorn

    from server.app import create_app
    from server.station import Station

    try:
        station = Station(settings)
    except ValueError as exc:
        print(f"forklift serve: {exc}", file=sys.stderr)
        return 2
    if station.generated_admin_token:
        print("=" * 72)
        print("First admin token (shown once, stored hashed; keep it):")
        print(f"  {station.generated_admin_token}")
        print("=" * 72, flush=True)
    print(
        f"forklift serve: console http://{settings.host}:{settings.port}/  API docs /docs  "
        f"3-D view port {settings.viser_port or 'off'}",
        flush=True,
    )
    app = create_app(station)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level.lower())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
