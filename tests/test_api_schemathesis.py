"""schemathesis against ``/openapi.json`` of a real station (uvicorn on loopback, the fake robot):
generated requests, valid and invalid, for every operation, signed in as the admin. No answer may
be a server error, and every answer must be a status the document lists with a body of the schema
it gives (``not_a_server_error``, ``status_code_conformance``, ``response_schema_conformance``).

The example count per operation is bounded (``EXAMPLES``) so the test stays under a minute.
"""

from __future__ import annotations

import hypothesis
import hypothesis.errors
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase
from schemathesis.checks import not_a_server_error
from schemathesis.core.failures import Failure, FailureGroup
from schemathesis.specs.openapi.checks import response_schema_conformance, status_code_conformance
from server_support import FAKE_TARGET, auth, fake_station_settings, station_server

pytestmark = pytest.mark.integration

EXAMPLES = 12  # per operation and generation mode
CHECKS = [not_a_server_error, status_code_conformance, response_schema_conformance]
# Revoking token ids at random would revoke the admin token this run signs in with: those calls use
# an id that does not exist (the revocation itself is covered in test_api.py).
FIXED_PATH = {("DELETE", "/api/tokens/{token_id}"): {"token_id": 2**62}}
# the zip upload's body is raw bytes, like application/octet-stream
schemathesis.serializer.alias("application/zip", "application/octet-stream")


def run_operation(op, mode, base_url: str, statuses: list[int]) -> list[str]:
    """Up to EXAMPLES generated cases of ``op``; returns the failures found (as text) and adds the
    answers' status codes to ``statuses``."""
    found: list[str] = []
    strategy = op.as_strategy(
        generation_mode=mode, path_parameters=FIXED_PATH.get((op.method.upper(), op.path))
    )

    @hypothesis.given(case=strategy)
    @hypothesis.settings(
        max_examples=EXAMPLES,
        deadline=None,
        database=None,
        derandomize=True,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    def check(case) -> None:
        try:
            response = case.call(base_url=base_url, headers=auth(), timeout=30)
            statuses.append(response.status_code)
            case.validate_response(response, checks=CHECKS, headers=auth())
        except (Failure, FailureGroup) as exc:
            found.append(f"{op.method.upper()} {op.path} ({mode.value}): {exc}")

    try:
        check()
    except hypothesis.errors.Unsatisfiable:
        if mode is schemathesis.GenerationMode.POSITIVE:
            raise
        # nothing of this operation can be made invalid (no parameters, no body): nothing to test
    return found


@pytest.mark.timeout(240)
def test_every_operation_answers_as_documented_and_never_500(tmp_path):
    with station_server(fake_station_settings(tmp_path), FAKE_TARGET) as (station, port):
        station.supervisor.wait_for_state(timeout=60)
        base_url = f"http://127.0.0.1:{port}"
        schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
        operations = [r.ok() for r in schema.get_all_operations()]
        assert len(operations) > 25
        failures: list[str] = []
        statuses: list[int] = []
        for op in operations:
            for mode in (schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE):
                failures += run_operation(op, mode, base_url, statuses)
    print(f"schemathesis: {len(statuses)} requests, statuses {sorted(set(statuses))}")
    assert len(statuses) > 10 * len(operations)  # the run really exercised the API
    assert {200, 201, 404, 422} <= set(statuses)
    assert not failures, "\n\n".join(failures[:20])
