"""``forklift can home`` homes the lift too (on its lower end switch, as the stack does at start),
judged against the simulated CANopen drives' truth."""

from __future__ import annotations

import json

import pytest

from robot.can.cli import main as can_main
from robot.params import DEFAULT_PARAMS as P


@pytest.mark.parametrize("lift_start_m, on_switch", [(0.12, False), (0.0, True)])
def test_can_home_homes_the_lift_on_its_lower_end_switch(capsys, lift_start_m, on_switch):
    assert can_main(["home", "--start-deg", "20", "--lift-start-m", str(lift_start_m), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    lift = out["lift"]
    assert out["ok"] is True and lift["ok"] is True, lift
    assert lift["started_on_switch"] is on_switch
    # the encoder counted 0 at the unknown start height: the zero found is the bottom of the stroke
    assert lift["true_offset_increments"] == round(-lift_start_m * P.lift_increments_per_m)
    assert lift["offset_increments"] != 0 or lift_start_m == 0.0
    assert abs(lift["zero_error_m"]) <= 0.001, lift
    assert lift["final_height_m"] <= 0.001, lift  # and the forks went down to height 0 in truth
    assert lift["duration_s"] > 0


def test_can_home_refuses_a_lift_start_outside_the_stroke(capsys):
    assert can_main(["home", "--lift-start-m", "0.5", "--json"]) == 2
    assert "--lift-start-m" in capsys.readouterr().out
