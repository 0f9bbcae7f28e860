"""The ``forklift`` command: the one place that knows both the robot and the server.

It only parses the first word(s) and hands the rest of the command line to the layer that owns
the subcommand, importing it lazily so that ``forklift can home`` does not load the web server.
"""

from __future__ import annotations

import importlib
import sys

# (subcommand path) -> ("module", "function"); the function takes argv (list[str]) and returns
# an exit code. Longest match wins, so "sim run" goes to the scenario runner and the other
# "sim" commands to the simulator.
COMMANDS: dict[tuple[str, ...], tuple[str, str, str]] = {
    ("sim", "run"): ("robot.scenario.cli", "main_run", "run a scenario file headless"),
    ("sim", "explore"): ("robot.scenario.cli", "main_explore", "explore a scenario's world from scratch"),
    ("sim", "station"): ("server.sim_station", "main", "a headless battery-exchange station run"),
    ("sim",): ("robot.sim.cli", "main", "simulator experiments: square, straight"),
    ("can",): ("robot.can.cli", "main", "CANopen drives: home, status"),
    ("calibrate",): ("robot.calibration", "main", "estimate wheel radius and steering offset"),
    ("eval",): ("robot.scenario.cli", "main_eval", "run the evaluation suite"),
    ("map", "build"): ("robot.slam.cli", "main_build", "build a map from a laser log (graph SLAM)"),
    ("serve",): ("server.serve", "main", "start the station server with the robot"),
    ("robot",): ("robot.vda5050.cli", "main", "only the robot, a VDA 5050 vehicle over MQTT"),
}


def _usage() -> str:
    lines = ["usage: forklift COMMAND [ARGS...]", "", "commands:"]
    for path, (_, _, help_text) in COMMANDS.items():
        lines.append(f"  {' '.join(path):<12} {help_text}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    for n in (2, 1):
        key = tuple(args[:n])
        if len(key) == n and key in COMMANDS:
            module_name, func_name, _ = COMMANDS[key]
            rest = args[n:]
            func = getattr(importlib.import_module(module_name), func_name)
            return int(func(rest) or 0)
    print(f"forklift: unknown command {' '.join(args[:2])!r}\n\n{_usage()}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
