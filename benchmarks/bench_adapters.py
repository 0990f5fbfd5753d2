"""Ingest throughput per adapter: source frames per second per core, file -> Takes, and file ->
validated shard rows (adapter + the shared retargeting stage + schema check).

Inputs: the project's sample corpus (every format, written fresh into a temporary folder) and the
shared real files of each format when present.  The reference in the same run is the BVH
adapter on the same corpus (each format's rate is also given as a ratio to it).  CPU time of this
process is reported beside wall time, since the machine may be shared.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from animgan.adapters import adapter_for
from animgan.adapters.base import AdapterError
from animgan.ops.clips import take_to_clips
from animgan.pipeline.rows import clips_to_table
from animgan.schemas.shards import validate_table

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
REAL = {
    "ntu": "ntu",
    "mmm": "kit",
    "optitrack": "csv",
    "vicon": "csv",
    "c3d": "csv",
    "bvh": "bvh",
    "smpl": "amass",
    "humanml3d": "humanml3d",
}
COLUMNS = ["case", "files", "source_frames", "read_fps", "read_cpu_fps", "e2e_fps", "e2e_cpu_fps", "vs_bvh"]


def _files(sample: Path) -> dict[str, list[Path]]:
    by: dict[str, list[Path]] = {}
    for f in sorted(sample.rglob("*")):
        if f.is_file():
            a = adapter_for(f)
            if a is not None:
                by.setdefault(f"{a.name} (sample)", []).append(f)
    for name, folder in REAL.items():
        d = SHARED / folder
        if d.is_dir():
            for f in sorted(d.iterdir()):
                a = adapter_for(f) if f.is_file() else None
                if a is not None and a.name == name:
                    by.setdefault(f"{name} (shared)", []).append(f)
    return by


def _measure(files: list[Path], repeats: int) -> dict:
    frames = 0
    best = {"read": (1e9, 1e9), "e2e": (1e9, 1e9)}
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        takes = []
        for f in files:
            try:
                takes += list(adapter_for(f).read(f))
            except AdapterError:
                continue
        w1, c1 = time.perf_counter(), time.process_time()
        for t in takes:
            try:
                validate_table(clips_to_table(take_to_clips(t)))
            except Exception:  # noqa: BLE001 (a refused take costs what it costs)
                continue
        w2, c2 = time.perf_counter(), time.process_time()
        frames = sum(len(t.times) for t in takes)
        best["read"] = min(best["read"], (w1 - w0, c1 - c0))
        best["e2e"] = min(best["e2e"], (w2 - w0, c2 - c0))

    def rate(x):
        return round(frames / x, 1) if x > 0 and frames else None

    return {
        "files": len(files),
        "source_frames": frames,
        "read_fps": rate(best["read"][0]),
        "read_cpu_fps": rate(best["read"][1]),
        "e2e_fps": rate(best["e2e"][0]),
        "e2e_cpu_fps": rate(best["e2e"][1]),
    }


def run(quick: bool) -> list[dict]:
    from animgan.pipeline.sample_corpus import write_corpus

    with tempfile.TemporaryDirectory() as tmp:
        write_corpus(Path(tmp), seed=0)
        rows = []
        for case, files in sorted(_files(Path(tmp)).items()):
            if case.startswith("video"):
                continue  # bench_video
            rows.append({"case": case, **_measure(files[:6] if quick else files, 1 if quick else 3)})
    ref = next((r["e2e_cpu_fps"] for r in rows if r["case"] == "bvh (sample)"), None)
    for r in rows:
        r["vs_bvh"] = round(r["e2e_cpu_fps"] / ref, 2) if ref and r["e2e_cpu_fps"] else None
    return rows


def summarize(rows: list[dict]) -> dict:
    lines = [
        f"{r['case']}: {r['e2e_cpu_fps']} source frames/s per core end to end ({r['read_cpu_fps']} reading alone)"
        for r in rows
    ]
    return {"lines": lines}
