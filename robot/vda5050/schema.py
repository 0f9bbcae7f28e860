"""The standard's official JSON schemas (``schemas/<version>/<topic>.schema``), loaded once each.

Incoming ``order`` and ``instantActions`` messages are validated with these at run time before
anything in them is used; the tests validate every outgoing message with them too. The published
2.0.0 ``state.schema`` has a trailing comma (invalid JSON), so trailing commas are removed before
parsing; the files themselves stay as published (see ``schemas/README.md``).
"""

from __future__ import annotations

import functools
import json
import re
from pathlib import Path
from typing import Any

from jsonschema import Draft202012Validator

SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"
VERSIONS = ("3.0.0", "2.0.0")
TOPICS = ("order", "instantActions", "state", "visualization", "connection", "factsheet")
_TRAILING_COMMA = re.compile(r",(\s*[\]}])")


@functools.cache
def validator(version: str, topic: str) -> Draft202012Validator:
    """The validator of one topic's schema; ``ValueError`` for an unknown version or topic."""
    if version not in VERSIONS:
        raise ValueError(f"VDA 5050 version must be one of {VERSIONS}, got {version!r}")
    path = SCHEMA_DIR / version / f"{topic}.schema"
    if not path.is_file():
        raise ValueError(f"no VDA 5050 {version} schema for topic {topic!r}")
    schema = json.loads(_TRAILING_COMMA.sub(r"\1", path.read_text(encoding="utf-8")))
    return Draft202012Validator(schema)


def errors(version: str, topic: str, message: Any) -> list[str]:
    """Every schema violation of ``message``, each naming the field path; [] when valid."""
    found = []
    for err in sorted(validator(version, topic).iter_errors(message), key=lambda e: list(e.path)):
        where = "/".join(str(p) for p in err.absolute_path) or "(message)"
        found.append(f"{where}: {err.message}")
    return found
