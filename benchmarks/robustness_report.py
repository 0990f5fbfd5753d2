"""`python -m benchmarks.robustness_report [--scale N] [--kills N] [--fuzz-examples N] [--soak-rounds N] [--no-shared]`:
the robustness checks of tests/test_robustness_*.py at a larger scale, as one honest report.

1. bad inputs: every kind of damage (tests/robustness_corpus.py) to sample-corpus files and to a
   few real files from the shared data, classified in a sandboxed child (memory cap, per-file alarm):
   refused cleanly / read (damage left a valid file) / ignored (no adapter claims it) / crash / hang;
2. fuzzing: the hypothesis properties with more examples;
3. kills: SIGKILL `build` at random points, resume, compare with an uninterrupted build;
4. shards: the tamper checks;
5. soak (benchmarks/soak.py): rounds of inputs rewritten, removed and added between and during
   builds, random SIGINT/SIGKILL, two builds racing on one OUT, each round checked against a fresh
   build.
Exits 1 if anything crashed, hung or lost data (so a `make robustness` target fails), else 0.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
import robustness_corpus as rc  # noqa: E402

CLEAN = ("refused", "ok", "no-adapter")


def shared_samples(per_adapter: int, max_bytes: int = 8 * 2**20) -> dict[str, list[Path]]:
    """A few real files per adapter from the shared data (small ones, so the mutations stay cheap)."""
    from conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        return {}
    found = rc.good_files(SHARED_DATA)
    rng = random.Random(0)
    out = {}
    for k, files in found.items():
        small = [f for f in files if f.stat().st_size <= max_bytes and not k.startswith("video")]
        rng.shuffle(small)
        if small:
            out[k] = sorted(small[:per_adapter])
    return out


def bad_inputs(work: Path, scale: int, shared: bool) -> dict:
    good = rc.write_small_corpus(work / "good", seconds=2.0, per_format=2 + scale)
    sources = {"sample": good}
    if shared:
        sources["shared"] = shared_samples(per_adapter=scale + 1)
    report = {"kinds": {}, "by_adapter": {}, "failures": [], "tried": 0, "good_files": {}}
    for origin, files in sources.items():
        report["good_files"][origin] = {k: len(v) for k, v in files.items()}
        pairs = rc.materialise(rc.all_bad_inputs(files, seed=scale, n_trunc=12 * scale), work / f"bad-{origin}")
        results = rc.check_files([p for _, p in pairs])
        report["tried"] += len(pairs)
        for (b, _p), r in zip(pairs, results):
            row = report["kinds"].setdefault(b.kind, {})
            row[r["outcome"]] = row.get(r["outcome"], 0) + 1
            arow = report["by_adapter"].setdefault(r.get("adapter") or "(none)", {})
            arow[r["outcome"]] = arow.get(r["outcome"], 0) + 1
            if r["outcome"] not in CLEAN:
                report["failures"].append(
                    {
                        "kind": b.kind,
                        "origin": origin,
                        "source": b.source,
                        "stage": r.get("stage"),
                        "outcome": r["outcome"],
                        "error": r.get("error"),
                    }
                )
        report["peak_mb_max"] = max([report.get("peak_mb_max", 0)] + [r.get("peak_mb", 0) for r in results])
    return report


def run_pytest(test: str, env: dict, timeout: int) -> dict:
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(REPO / "tests" / test)],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
        timeout=timeout,
        cwd=REPO,
    )
    tail = [ln for ln in p.stdout.splitlines() if ln.strip()][-12:]
    return {
        "ok": p.returncode == 0,
        "seconds": round(time.monotonic() - t0, 1),
        "summary": tail[-1] if tail else "",
        "tail": tail if p.returncode else [],
    }


def kills(work: Path, n: int) -> dict:
    import test_robustness_kill as tk

    from animgan.schemas import manifest as mf

    src = work / "killsrc"
    rc.write_small_corpus(src, seconds=3.0, per_format=2)
    ref = work / "killref"
    t0 = time.monotonic()
    tk.run_build(src, ref)
    ref_s = time.monotonic() - t0
    ref_shards, ref_table = tk.shard_list(ref), mf.read_table(ref)
    rng = random.Random(7)
    out = {"attempts": 0, "killed": 0, "reader_views": {}, "reruns_identical": 0, "reruns": 0, "problems": []}
    r = 0
    while out["attempts"] < n:
        folder = work / f"kill{r}"
        for _ in range(rng.choice((1, 2, 3))):  # several kills on one folder, resuming each time
            out["attempts"] += 1
            out["killed"] += tk.killed_build(src, folder, rng.uniform(0.05, 1.0) * ref_s)
            try:
                view = tk.reader_view_is_sound(folder)
            except AssertionError as e:
                view = "BROKEN"
                out["problems"].append(f"kill {out['attempts']}: {e}")
            out["reader_views"][view] = out["reader_views"].get(view, 0) + 1
        tk.run_build(src, folder)
        out["reruns"] += 1
        same = (
            tk.shard_list(folder) == ref_shards and mf.read_table(folder).equals(ref_table) and not tk.leftovers(folder)
        )
        out["reruns_identical"] += same
        if not same:
            out["problems"].append(f"rerun {r}: differs from the uninterrupted build or left {tk.leftovers(folder)}")
        r += 1
    return out


def table(rows: dict[str, dict[str, int]], title: str) -> list[str]:
    cols = ["refused", "ok", "no-adapter", "crash", "hang"]
    lines = [f"{title:<34}" + "".join(f"{c:>11}" for c in cols)]
    for k in sorted(rows):
        lines.append(f"{k:<34}" + "".join(f"{rows[k].get(c, 0):>11}" for c in cols))
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=int, default=3, help="more source files and truncation offsets")
    ap.add_argument("--kills", type=int, default=30)
    ap.add_argument("--fuzz-examples", type=int, default=1000, help="hypothesis examples per parser")
    ap.add_argument("--soak-rounds", type=int, default=200, help="rounds of the soak (0: none)")
    ap.add_argument("--no-shared", action="store_true", help="leave the shared real files out")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    say = lambda *ls: print(*ls, sep="\n", flush=True)  # noqa: E731  (each part as it ends)
    res: dict = {}
    with tempfile.TemporaryDirectory(prefix="animgan-robustness-") as d:
        work = Path(d)
        b = res["bad_inputs"] = bad_inputs(work, a.scale, not a.no_shared)
        say(
            f"bad inputs: {b['tried']} tried, {len(b['kinds'])} kinds, from {b['good_files']}",
            *table(b["kinds"], "kind"),
            "",
            *table(b["by_adapter"], "adapter"),
            "",
            f"clean: {sum(v for r in b['kinds'].values() for o, v in r.items() if o in CLEAN)} of {b['tried']}; "
            f"crash or hang: {len(b['failures'])}; largest traced peak {b.get('peak_mb_max', 0)} MB",
            *[
                f"  FAIL {f['kind']} ({f['origin']}, {f['stage']}): {f['outcome']}: {(f['error'] or '')[:160]}"
                for f in b["failures"][:30]
            ],
            "",
        )
        k = res["kills"] = kills(work, a.kills)
        say(
            f"kills: {k['killed']} of {k['attempts']} builds killed mid-way; reader saw {k['reader_views']}; "
            f"{k['reruns_identical']} of {k['reruns']} resumed builds identical to the uninterrupted one",
            *[f"  PROBLEM {p}" for p in k["problems"]],
        )
        res["shards"] = run_pytest("test_robustness_shards.py", {}, 600)
        say(f"shards: {'pass' if res['shards']['ok'] else 'FAIL'} - {res['shards']['summary']}", *res["shards"]["tail"])
        res["fuzz"] = run_pytest("test_robustness_fuzz.py", {"ROBUSTNESS_EXAMPLES": str(a.fuzz_examples)}, 7200)
        say(
            f"fuzz ({a.fuzz_examples} examples per parser): {'pass' if res['fuzz']['ok'] else 'FAIL'} "
            f"- {res['fuzz']['summary']} ({res['fuzz']['seconds']} s)",
            *res["fuzz"]["tail"],
        )
        soak_ok = True
        if a.soak_rounds:
            from benchmarks import soak

            soak_ok = soak.main(["--rounds", str(a.soak_rounds)]) == 0
    res["seconds"] = round(time.monotonic() - t0, 1)
    say(f"total {res['seconds']} s")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(res, indent=1, default=str))
    bad = b["failures"] or not res["fuzz"]["ok"] or k["problems"] or not res["shards"]["ok"] or not soak_ok
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
