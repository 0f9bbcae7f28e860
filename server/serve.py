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
    p.add_argument("--mqtt-url", dest="mqtt_url",
                   help="external MQTT broker for VDA 5050, mqtt[s]://[user:password@]host[:port] "
                        "(default: $FORKLIFT_MQTT_URL; unset: an embedded broker on 127.0.0.1)")
    p.add_argument("--mqtt-port", dest="mqtt_port", type=int,
                   help="port of the embedded MQTT broker (default 1883; 0: none, VDA 5050 off)")
    p.add_argument("--vda5050-version", dest="vda5050_version", help="3.0.0 (default) or 2.0.0")
    p.add_argument("--serial", dest="robot_serial", help="the forklift's VDA 5050 serialNumber (FL-1)")
    p.add_argument("--robots", type=int, help="simulated forklifts in one world, FL-1..FL-N (default 1)")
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

    broker, mqtt_url = start_broker(settings)
    try:
        station = Station(settings, mqtt_url=mqtt_url)
    except ValueError as exc:
        print(f"forklift serve: {exc}", file=sys.stderr)
        if broker is not None:
            broker.stop()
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
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level.lower())
    finally:
        if broker is not None:
            broker.stop()
    return 0


def start_broker(settings) -> tuple[object | None, str]:
    """The embedded MQTT broker, unless an external one is set or ``mqtt_port`` is 0. A port in use
    does not stop the server: it says so and runs without VDA 5050 (the robot is still served)."""
    from server.settings import redact_url

    if settings.mqtt_url:
        print(f"forklift serve: VDA 5050 {settings.vda5050_version} on the broker "
              f"{redact_url(settings.mqtt_url)}", flush=True)
        return None, ""
    if not settings.mqtt_port:
        return None, ""
    from server.mqtt_broker import BrokerPortBusy, EmbeddedBroker

    broker = EmbeddedBroker(settings.mqtt_port)
    try:
        broker.start_in_background()
    except BrokerPortBusy as exc:
        print(f"forklift serve: embedded MQTT broker not started: {exc}; VDA 5050 is off. Use another "
              "port (--mqtt-port N, FORKLIFT_MQTT_PORT) or that broker (FORKLIFT_MQTT_URL=mqtt://...), "
              "or --mqtt-port 0 to silence this.", file=sys.stderr, flush=True)
        return None, ""
    print(f"forklift serve: VDA 5050 {settings.vda5050_version} on the embedded MQTT broker {broker.url}",
          flush=True)
    return broker, broker.url


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
