"""The quickest part of the fault-injection script (tests/fault_injection.py): a real server, the
simulated forklift on CANopen, a mission under way, then the host's side of the CAN bus goes silent.
The drives' own heartbeat watch must stop the forklift (in ground truth), the API must say so,
and the history must be kept. The full script (robot process and server kills too) is run by hand.
"""

from __future__ import annotations

import fault_injection
import pytest

pytestmark = pytest.mark.integration


def test_a_silent_can_bus_stops_the_forklift_and_keeps_the_history(tmp_path):
    (result,) = fault_injection.run(("can",), sim_speed=1.0, data_dir=tmp_path / "data")
    assert result["standstill"]["standstill_s"] is not None, result  # stood still in ground truth
    state = result["api"]["state"]
    assert state["drives_ok"] is False and "drive_fault" in state["errors"], result
    later = result["api_later"]["mission"]  # the navigation the drives served ends, and the mission
    assert later["status"] == "failed" and "drive fault" in later["reason"], result
    history = result["history"]
    assert history["ok"] and history["lost_missions"] == [] and history["lost_runs"] == [], result
    assert result["trajectory_samples"] > 0, result
    table = fault_injection.table([result])
    assert table.splitlines()[1].startswith("can"), table
