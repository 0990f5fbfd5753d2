"""Where a build's CPU time goes per input, from the reads' own clocks (`InputResult.seconds`):
the inner path's steps summed, and each read's overhead outside them (hashing, stamps, the
cache lookup, the part write), for report.json and `make bench`."""

from __future__ import annotations

import numpy as np

from animgan.pipeline.ingest import INNER_STEPS, InputResult


def read_timings(results: list[InputResult]) -> dict:
    """CPU seconds by step over the inputs read in this build (not those reused from their parts),
    and the per-input overhead outside the inner path in ms: median, 90th percentile."""
    timed = [r.seconds for r in results if r.seconds]
    if not timed:
        return {"inputs_read": 0}
    outside = np.array([s["total"] - sum(s[k] for k in INNER_STEPS) for s in timed]) * 1e3
    return {
        "inputs_read": len(timed),
        "cpu_s": {k: round(sum(s[k] for s in timed), 3) for k in (*INNER_STEPS, "total")},
        "outside_inner_ms": {
            "median": round(float(np.median(outside)), 3),
            "p90": round(float(np.percentile(outside, 90)), 3),
        },
    }
