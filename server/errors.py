"""The station's memory of errors: when each one began, and whether an operator acknowledged it.

The robot reports its current errors in every state snapshot, without history. An operator needs
to know since when an error stands, and to acknowledge the ones that were read (so new ones stand
out) without releasing the e-stop. An error is one *occurrence* per (source, code): it begins when
the code first appears and ends when a snapshot no longer lists it; an acknowledgement holds for
that occurrence only, so the same code coming back later is new and unacknowledged.

Acknowledged warnings leave the ``errors`` list (they move to ``acknowledged_errors``); acknowledged
fatal errors stay in ``errors`` flagged ``acknowledged``, because a fatal condition that persists
still blocks the robot and must stay in sight.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from server.db import utcnow


@dataclass
class _Occurrence:
    since: str  # wall clock, ISO-8601 UTC
    since_robot_t: float | None  # the robot's clock when it was first reported (None: server-made)
    acknowledged: bool = False


class ErrorBook:
    """Thread-safe: ``observe`` runs on the supervisor's thread, the rest on request threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._open: dict[tuple[str, str], _Occurrence] = {}

    def observe(self, source: str, codes: list[str], robot_t: float | None = None) -> None:
        """The codes ``source`` reports now: new ones begin, missing ones end."""
        now = set(codes)
        with self._lock:
            for key in [k for k in self._open if k[0] == source and k[1] not in now]:
                del self._open[key]
            for code in now:
                if (source, code) not in self._open:
                    self._open[(source, code)] = _Occurrence(utcnow(), robot_t)

    def annotate(self, source: str, errors: list[dict[str, Any]]) -> tuple[list[dict], list[dict]]:
        """``errors`` (dicts with code/message/level) with ``since``, ``since_robot_t`` and
        ``acknowledged`` added, split into (listed, acknowledged warnings)."""
        listed: list[dict] = []
        acked: list[dict] = []
        with self._lock:
            for e in errors:
                occ = self._open.get((source, e["code"]))
                if occ is None:  # not observed yet (first snapshot in flight): begins now
                    occ = self._open[(source, e["code"])] = _Occurrence(utcnow(), None)
                d = {**e, "since": occ.since, "since_robot_t": occ.since_robot_t}
                d["acknowledged"] = occ.acknowledged
                (acked if occ.acknowledged and e.get("level") != "fatal" else listed).append(d)
        return listed, acked

    def acknowledge(self, codes: list[str] | None = None) -> list[str]:
        """Acknowledge the open occurrences of ``codes`` (all open ones when None); returns the
        codes newly acknowledged. Unknown codes raise ValueError naming them."""
        with self._lock:
            if codes is not None:
                known = {k[1] for k in self._open}
                unknown = sorted(set(codes) - known)
                if unknown:
                    raise ValueError(f"no such error is listed: {', '.join(unknown)}")
            done = []
            for (_, code), occ in self._open.items():
                if (codes is None or code in codes) and not occ.acknowledged:
                    occ.acknowledged = True
                    done.append(code)
            return sorted(set(done))
