"""TEST-ONLY robot process target: the real robot process whose navigator warm-up takes a minute.

Stands for the worst start a robot process has (a cold numba cache compiling every kernel, a
large map to prepare) without waiting that long for real: ``Navigator.warm_up`` sleeps
``SLOW_WARM_UP_S`` first. Used to check that a (re)started robot reports before it is warm.
"""

from __future__ import annotations

import time

SLOW_WARM_UP_S = 60.0


def run_slow_warmup_robot(config, commands, states) -> None:
    from robot.nav.navigator import Navigator
    from robot.runtime.process import run_robot_process

    warm_up = Navigator.warm_up

    def slow(self, pose):
        time.sleep(SLOW_WARM_UP_S)
        warm_up(self, pose)

    Navigator.warm_up = slow
    run_robot_process(config, commands, states)
