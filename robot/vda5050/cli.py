"""``forklift robot --mqtt-url URL --serial FL-2``: only the vehicle side, no server.

Runs the robot process (the simulated forklift by default, or the hardware with ``--no-sim``) in
this process, reachable only as a VDA 5050 vehicle over the broker at ``--mqtt-url``
(``$FORKLIFT_MQTT_URL``), for a forklift whose computer is not the station server's. Ctrl+C or
SIGTERM stops it cleanly: the drives are stopped, ``OFFLINE`` is published, the bus released.
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
from pathlib import Path

from robot.mapfile import load_map, station_or_pose

REPO_ROOT = Path(__file__).resolve().parents[2]




def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="forklift robot", description="the robot process as a VDA 5050 "
                                "vehicle over MQTT, without the station server")
    p.add_argument("--mqtt-url", default=os.environ.get("FORKLIFT_MQTT_URL", ""),
                   help="mqtt[s]://[user:password@]host[:port] (default: $FORKLIFT_MQTT_URL)")
    p.add_argument("--serial", default="FL-1", help="serialNumber of this forklift (default FL-1)")
    p.add_argument("--manufacturer", default="forklift-station")
    p.add_argument("--vda5050-version", dest="version", default="3.0.0", choices=("3.0.0", "2.0.0"))
    p.add_argument("--interface", default="", help="topic's first level (default vda5050 / uagv)")
    p.add_argument("--map", default=str(REPO_ROOT / "maps" / "service_station.yaml"), help="ROS map YAML")
    p.add_argument("--start", help="simulation: the true start, a station name or x,y,yaw (default: start)")
    p.add_argument("--sim-speed", type=float, default=1.0)
    p.add_argument("--no-sim", dest="sim", action="store_false", help="real hardware (CAN drives)")
    p.add_argument("--can-interface", default="virtual")
    p.add_argument("--can-channel", default="")
    p.add_argument("--can-bitrate", type=int, default=500_000)
    p.add_argument("--tls-ca-file", default="")
    p.add_argument("--tls-insecure", action="store_true", help="accept any broker certificate (testing only)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--world", default="", help="simulation: share the simulated world NAME with the other "
                   "forklifts on the broker (robot.runtime.world_link); default: a world of its own")
    p.add_argument("--peers", default="", help="with --world: the serials (comma separated) simulated time "
                   "waits for at the start")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from robot.can.bus import CanBusConfig
    from robot.runtime.config import RuntimeConfig
    from robot.runtime.process import run_robot_process
    from robot.vda5050.protocol import VdaConfig

    if not args.mqtt_url:
        print("forklift robot: give --mqtt-url (or set FORKLIFT_MQTT_URL)", file=sys.stderr)
        return 2
    try:
        vda = VdaConfig(mqtt_url=args.mqtt_url, serial_number=args.serial, manufacturer=args.manufacturer,
                        version=args.version, interface_name=args.interface, tls_ca_file=args.tls_ca_file,
                        tls_insecure=args.tls_insecure)
        bundle = load_map(args.map)
        start = station_or_pose(args.start, bundle.stations, "--start") if args.start else None
        channel = args.can_channel or f"forklift-{args.serial}"  # one virtual bus per forklift
        world = None
        if args.world:
            from robot.runtime.config import WorldConfig

            peers = tuple(p.strip() for p in args.peers.split(",") if p.strip())
            world = WorldConfig(mqtt_url=args.mqtt_url, serial=args.serial, peers=peers, world=args.world,
                                tls_ca_file=args.tls_ca_file, tls_insecure=args.tls_insecure)
        config = RuntimeConfig(map_yaml=str(Path(args.map).resolve()), sim=args.sim, sim_speed=args.sim_speed,
                               can=CanBusConfig(args.can_interface, channel, args.can_bitrate),
                               start_pose=start, seed=args.seed, vda5050=vda, world=world)
    except ValueError as exc:
        print(f"forklift robot: {exc}", file=sys.stderr)
        return 2

    def stop(signum, frame):  # SIGTERM: leave the loop like Ctrl+C, through its cleanup
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    print(f"forklift robot: VDA 5050 {vda.version} vehicle {vda.serial_number} on {vda.topic_prefix}/...",
          flush=True)
    states: queue.Queue = queue.Queue(maxsize=1)  # nobody reads it: the newest state replaces the last
    try:
        run_robot_process(config, queue.Queue(), states)
    except KeyboardInterrupt:
        print("forklift robot: stopped", flush=True)
    return 0
