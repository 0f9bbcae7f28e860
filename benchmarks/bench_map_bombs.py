"""Memory a hostile map upload costs the server: peak RSS growth while it is refused.

    python3 benchmarks/bench_map_bombs.py

Each case runs in its own fresh process (so one case's peak does not hide the next): the bomb
is built there first (small on disk), then ``MapStore`` (the code behind the upload routes, with
the default limits) is handed it and the growth of the process' peak RSS (``ru_maxrss``) and
tracemalloc's peak over that call are printed, with what the store answered. Cases: a 1 MB zip
inflating to 1 GiB (declaring it, and lying that it holds 1000 bytes), a 79 KB 8000 x 8000 PNG,
a 27-byte PGM header claiming 20000 x 20000 pixels, and for scale a valid map at the pixel limit
(4000 x 4000).
"""

from __future__ import annotations

import io
import json
import resource
import subprocess
import sys
import tempfile
import tracemalloc
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
YAML = ("image: {image}\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
CASES = ("zip_1gib", "zip_1gib_lying", "png_8000", "pgm_header_20000", "valid_4000")


def _zip_bomb(lying: bool = False) -> bytes:
    """1 GiB of zeros deflated; ``lying``: its local and central headers declare 1000 bytes."""
    buf = io.BytesIO()
    chunk = bytes(1 << 20)
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("m.yaml", YAML.format(image="m.pgm"))
        with zf.open("m.pgm", "w") as f:
            for _ in range(1024):
                f.write(chunk)
    data = bytearray(buf.getvalue())
    if lying:
        info = zipfile.ZipFile(io.BytesIO(bytes(data))).getinfo("m.pgm")
        for at in (info.header_offset + 22, data.rfind(b"PK\x01\x02") + 24):
            data[at:at + 4] = (1000).to_bytes(4, "little")
    return bytes(data)


def _png(side: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("L", (side, side), 254).save(buf, format="PNG")
    return buf.getvalue()


def run_case(case: str) -> dict:
    sys.path.insert(0, str(REPO))
    from server.db import Store
    from server.maps import MapStore

    tmp = Path(tempfile.mkdtemp())
    store = MapStore(Store(tmp / "db.sqlite"), tmp / "maps")
    if case.startswith("zip_1gib"):
        payload = _zip_bomb(lying=case.endswith("lying"))

        def call():
            return store.upload_zip("bomb", payload, "bench")
    else:
        image = {"png_8000": lambda: _png(8000), "valid_4000": lambda: _png(4000),
                 "pgm_header_20000": lambda: b"P5\n20000 20000\n255\n" + b"\0" * 8}[case]()
        payload = image
        name = "m.png" if case != "pgm_header_20000" else "m.pgm"

        def call():
            return store.upload("bomb", YAML.format(image=name), image, None, "bench")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    try:
        answer = f"stored: {call()}"
    except Exception as exc:  # the answer is what we report
        answer = f"{type(exc).__name__}: {exc}"
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"case": case, "payload_bytes": len(payload), "rss_growth_mb": (after - before) / 1024,
            "tracemalloc_peak_mb": peak / 2**20, "answer": answer[:160]}


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--case":
        print(json.dumps(run_case(sys.argv[2])))
        return
    for case in CASES:
        out = subprocess.run([sys.executable, __file__, "--case", case], capture_output=True, text=True,
                             cwd=REPO, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{r['case']:18s} payload {r['payload_bytes']:>10d} B  peak RSS +{r['rss_growth_mb']:7.1f} MB  "
              f"tracemalloc peak {r['tracemalloc_peak_mb']:7.1f} MB  -> {r['answer']}")


if __name__ == "__main__":
    main()
