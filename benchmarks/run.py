"""`python -m benchmarks.run [--quick] [--json OUT.json] [--only NAME ...]`: run every benchmark,
print one table, write the results as JSON (default bench-results/bench.json).

A benchmark is a module `benchmarks/bench_<name>.py` with

    run(quick: bool) -> list[dict]          one row per case: "case" plus numbers (None = failed)

and optionally

    summarize(rows) -> dict                 JSON-ready summary; its "lines" are printed
    COLUMNS: list[str]                      which row keys the table shows (default: all scalars)

A metric "<x>_<unit>" that is None is shown as FAIL(reason) when the row has "<x>_error".
Modules are found by name, so a new benchmark needs no edit here.  The runner only reports: it
exits 0 whatever the numbers are (a crash in one benchmark is recorded and the others still run).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import platform
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

REPO = Path(__file__).resolve().parents[1]
DEFAULT_JSON = REPO / "bench-results" / "bench.json"
REASON_WIDTH = 24  # FAIL(...) text shown in the table; the JSON keeps the full reason


@dataclass
class Bench:
    name: str
    run: Callable[[bool], list[dict]]
    summarize: Callable[[list[dict]], dict] | None = None
    columns: list[str] | None = None

    @classmethod
    def from_module(cls, name: str, module) -> "Bench":
        return cls(name, module.run, getattr(module, "summarize", None), getattr(module, "COLUMNS", None))


def discover() -> dict[str, Bench]:
    """Every benchmarks/bench_*.py module, by name (bench_bvh -> "bvh"), sorted."""
    pkg = importlib.import_module("benchmarks")
    found = {}
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("bench_"):
            module = importlib.import_module(f"benchmarks.{info.name}")
            found[info.name[len("bench_") :]] = Bench.from_module(info.name[len("bench_") :], module)
    return found


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for dist in ("animgan", "numpy", "scipy", "pyarrow", "pybvh", "bvhio"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def load() -> list[float] | None:
    """1/5/15-minute load averages: timings taken while other jobs share the cores read low."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def machine() -> dict:
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_at_end": load(),
        "cpu_count": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "versions": _versions(),
    }


def collect(benches: dict[str, Bench], quick: bool) -> dict:
    """Run each benchmark; one that raises is recorded as an error instead of stopping the rest."""
    results = {}
    for name, b in benches.items():
        t0 = time.perf_counter()
        entry: dict = {"rows": [], "summary": {}, "error": None}
        try:
            rows = b.run(quick)
            entry["rows"] = [{"bench": name, **r} for r in rows]
            if b.summarize is not None:
                entry["summary"] = b.summarize(entry["rows"])
        except Exception as e:  # report, don't crash: other benchmarks still run
            entry["error"] = f"{type(e).__name__}: {e}"
            entry["traceback"] = traceback.format_exc(limit=5)
        entry["seconds"] = round(time.perf_counter() - t0, 3)
        entry["columns"] = b.columns
        results[name] = entry
    return results


def _cell(row: dict, key: str) -> str:
    v = row.get(key)
    if v is None:
        err = row.get(key.rsplit("_", 1)[0] + "_error")
        if err:
            short = str(err).replace("\n", " ")
            return f"FAIL({short[:REASON_WIDTH] + ('...' if len(short) > REASON_WIDTH else '')})"
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.2f}" if abs(v) < 100 else f"{v:,.0f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def _scalar_keys(rows: list[dict]) -> list[str]:
    keys: list[str] = []
    for r in rows:
        for k, v in r.items():
            if k not in keys and not k.endswith("_error") and isinstance(v, (int, float, str, bool, type(None))):
                keys.append(k)
    return keys


def format_table(results: dict) -> str:
    """One table over every benchmark's rows (columns: bench, case, then the union of the rest)."""
    rows = [r for e in results.values() for r in e["rows"]]
    if not rows:
        return "(no rows)"
    cols = ["bench", "case"]
    for e in results.values():
        for k in e.get("columns") or _scalar_keys(e["rows"]):
            if k not in cols:
                cols.append(k)
    cells = [[_cell(r, k) for k in cols] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(cols)]
    numeric = [
        all(c[i].replace(",", "").replace(".", "").lstrip("-").isdigit() or c[i] == "-" for c in cells)
        for i in range(len(cols))
    ]

    def line(values):
        return "  ".join(v.rjust(w) if num else v.ljust(w) for v, w, num in zip(values, widths, numeric)).rstrip()

    out = [line(cols), line(["-" * w for w in widths])]
    out += [line(c) for c in cells]
    return "\n".join(out)


def report(results: dict, quick: bool, json_path: Path, out=None, load_at_start: list[float] | None = None) -> dict:
    """Print the table and summaries; write the JSON document (atomically) and return it."""
    out = out or sys.stdout
    print(format_table(results), file=out)
    for name, e in results.items():
        print(f"\n== {name} ({e['seconds']:.1f} s)", file=out)
        if e["error"]:
            print(f"benchmark crashed: {e['error']}", file=out)
        for ln in e["summary"].get("lines", []):
            print(ln, file=out)
    doc = {
        "created_unix": round(time.time(), 3),
        "quick": quick,
        "machine": {**machine(), "load_at_start": load_at_start},
        "benchmarks": results,
    }
    m = doc["machine"]
    print(
        f"\nload average (1/5/15 min) at start {load_at_start}, at end {m['load_at_end']}, "
        f"on {m['affinity'] or m['cpu_count']} cores",
        file=out,
    )
    json_path = Path(json_path)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = json_path.with_name(f".{json_path.name}.tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=str))
    tmp.replace(json_path)
    print(f"\nwrote {json_path}", file=out)
    return doc


def main(argv: Sequence[str] | None = None, benches: dict[str, Bench] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small deterministic subset, fewer repeats")
    ap.add_argument(
        "--json", type=Path, default=DEFAULT_JSON, help=f"output JSON (default {DEFAULT_JSON.relative_to(REPO)})"
    )
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks")
    args = ap.parse_args(argv)
    benches = benches if benches is not None else discover()
    if args.only:
        unknown = sorted(set(args.only) - set(benches))
        if unknown:
            ap.error(f"unknown benchmark(s) {', '.join(unknown)}; have {', '.join(benches)}")
        benches = {k: v for k, v in benches.items() if k in args.only}
    load_at_start = load()
    results = collect(benches, args.quick)
    report(results, args.quick, args.json, load_at_start=load_at_start)
    return 0


if __name__ == "__main__":
    sys.exit(main())
