"""``forklift eval --dask ADDRESS``: the trials as tasks on an existing Dask cluster.

Each trial is one task (``distributed.Client.submit``), the longest expected first; results are
gathered as they complete and put back in job order, so the report is the one a local run writes
for the same seeds. The workers import this project: every worker machine needs forklift-station
installed at the same version (and the same scenario and map files). That is checked, not assumed:
before anything runs, every worker reports its code fingerprint (version + hash of the ``robot``
sources), and every task result carries it again (a worker may join later); a mismatch stops the
run with the names of the workers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from robot.scenario.eval import Job, _run_job, _store_plot, code_fingerprint, sort_results

CONNECT_TIMEOUT_S = 30.0


def _worker_fingerprint() -> str:
    """Runs on each worker (imported there by name: a worker without the project fails to import it)."""
    from robot.scenario.eval import code_fingerprint as fp

    return fp()


def _check_workers(client: Any, address: str, expected: str) -> None:
    workers = client.scheduler_info().get("workers", {})
    if not workers:
        raise ValueError(f"the Dask scheduler at {address} has no workers")
    try:
        prints = client.run(_worker_fingerprint)
    except Exception as exc:  # whatever unpickling the check on a worker without the project raises
        raise ValueError(f"a Dask worker cannot import the project ({exc}): install forklift-station "
                         f"{expected.split('+')[0]} on every worker") from None
    wrong = {w: p for w, p in prints.items() if p != expected}
    if wrong:
        listing = ", ".join(f"{w} has {p}" for w, p in sorted(wrong.items()))
        raise ValueError(f"Dask workers run another forklift-station than this one ({expected}): {listing}; "
                         "install the same version (and sources) on every worker")


def run_jobs_dask(jobs: list[Job], address: str, progress: bool = True,
                  order: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """Run every job on the Dask cluster whose scheduler listens at ``address`` (tcp://host:port)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError("--dask needs the 'distributed' package (pip install distributed)") from None
    from tqdm import tqdm

    expected = code_fingerprint()
    order = list(order if order is not None else range(len(jobs)))
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    results: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), unit="trial", disable=not progress, dynamic_ncols=True)
    try:
        _check_workers(client, address, expected)
        # higher priority runs first: the order's first job (the longest expected) gets the highest
        futures = [client.submit(_run_job, jobs[i], pure=False, priority=len(order) - rank, retries=1)
                   for rank, i in enumerate(order)]
        for fut in as_completed(futures, loop=client.loop):
            r = fut.result()
            if r.get("code") != expected:
                raise ValueError(f"a Dask worker ran forklift-station {r.get('code')} instead of {expected}: "
                                 "install the same version on every worker")
            r.pop("code", None)
            results.append(_store_plot(r))
            fut.release()
            bar.update()
    finally:
        bar.close()
        client.close()
    return sort_results(jobs, results)
