"""`python -m benchmarks.soak [--rounds 200] [--seed 0]`: the build under a changing world.

Each round changes the inputs (files and sidecars rewritten, removed, added), then runs one or two
real `animgan build` processes over one OUT and disturbs them: inputs rewritten while they are
read, SIGKILL or SIGINT at a random moment, a second build racing the first (it must exit 75 or
wait its turn).  Meanwhile a reader loops over the README's recipes (animgan.data, pandas, DuckDB
and polars over one snapshot of OUT) and checks each read is one whole generation: every clip
once, as many as that generation's manifests list, no file missing.  Then the same build is run
once more with the world quiet, and the round checks what a user would trust: `validate` passes,
the shards equal a fresh build of the inputs as they now are, no stage output outlives its ingest
set, no temporary is left, no traceback was printed.  The report counts rounds, kills,
interrupts, races, rewrites, reads, mixed reads and mismatches (the goal: 0).  Exits 1 on any.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
import robustness_corpus as rc  # noqa: E402

FORMATS = ("bvh", "ntu", "optitrack")


def library(work: Path) -> dict[str, list[Path]]:
    """Versions to put in the input slots: a few short takes per format (the project's writers)."""
    found = rc.write_small_corpus(work / "library", seconds=2.0, per_format=4)
    return {k: v for k, v in found.items() if k in FORMATS}


class World:
    """The input folder: slots `slot_NN.<ext>`, each holding one library version and maybe a sidecar."""

    def __init__(self, root: Path, lib: dict[str, list[Path]], rng: random.Random):
        self.root, self.lib, self.rng = root, lib, rng
        root.mkdir(parents=True, exist_ok=True)
        self.slots: dict[str, str] = {}  # slot name -> format
        for _ in range(6):
            self.add()

    def _place(self, name: str, fmt: str) -> None:
        src = self.rng.choice(self.lib[fmt])
        tmp = self.root / f".new_{name}"
        shutil.copyfile(src, tmp)
        os.replace(tmp, self.root / name)  # atomic, as editors and rsync do
        side = self.root / (Path(name).stem + ".labels.json")
        if self.rng.random() < 0.5:
            label = self.rng.choice(["walk", "run", "wave", "jump"])
            tmp = self.root / f".new_{side.name}"
            tmp.write_text(json.dumps({"label": label, "style": "soak", "subject": "s1"}))
            os.replace(tmp, side)
        else:
            side.unlink(missing_ok=True)

    def add(self) -> None:
        fmt = self.rng.choice(sorted(self.lib))
        ext = self.lib[fmt][0].name.split(".", 1)[1]
        name = f"slot_{len(self.slots) + self.rng.randrange(1000):04d}.{ext}"
        if name not in self.slots:
            self.slots[name] = fmt
            self._place(name, fmt)

    def rewrite(self) -> None:
        name = self.rng.choice(sorted(self.slots))
        self._place(name, self.slots[name])

    def remove(self) -> None:
        if len(self.slots) > 2:
            name = self.rng.choice(sorted(self.slots))
            del self.slots[name]
            (self.root / name).unlink(missing_ok=True)
            (self.root / (Path(name).stem + ".labels.json")).unlink(missing_ok=True)

    def change(self, n: int) -> None:
        for _ in range(n):
            self.rng.choice((self.add, self.rewrite, self.rewrite, self.remove))()


def start(src: Path, out: Path, stages: str, workers: int, wait: bool = False) -> subprocess.Popen:
    args = [
        sys.executable,
        "-m",
        "animgan",
        "build",
        str(src),
        "-o",
        str(out),
        "-q",
        "--stages",
        stages,
        "--workers",
        str(workers),
        "--embedding-epochs",
        "1",
    ] + (["--wait"] if wait else [])
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def finish(p: subprocess.Popen, timeout: float = 600) -> tuple[int, str]:
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        _, err = p.communicate()
        return -999, err
    return p.returncode, err


def _expected_rows(snap: Path) -> tuple[int, int]:
    """(real clips, all clips) a generation's manifests list."""
    from animgan.schemas import manifest as mf

    real = sum(s["rows"] for s in mf.load(snap)["shards"])
    stages = sum(
        s["rows"]
        for sub in ("augmented", "negatives")
        if (snap / sub / mf.MANIFEST).is_file()
        for s in mf.load(snap / sub)["shards"]
    )
    return real, real + stages


def read_once(out: Path) -> list[str]:
    """One pass of the README's recipes over one snapshot of OUT; what was not one whole generation."""
    import duckdb
    import pandas as pd
    import polars as pl

    import animgan.data as ad
    from animgan.schemas import manifest as mf

    if not (out / mf.CURRENT).is_file():
        time.sleep(0.01)
        return []  # nothing published yet
    snap = ad.snapshot(out)
    real, every = _expected_rows(snap)
    found = []
    ids = ad.load(snap, kinds=None, columns=["seq_id"]).column("seq_id").to_pylist()
    if len(ids) != len(set(ids)) or len(set(ids)) != every:
        found.append(
            f"animgan.data read {len(ids)} rows ({len(set(ids))} distinct) of {snap.name}, which lists {every}"
        )
    if real:
        n = len(pd.read_parquet(f"{snap}/shards", columns=["seq_id"]))
        if n != real:
            found.append(f"pandas read {n} real clips of {snap.name}, which lists {real}")
    ((n, d),) = duckdb.sql(
        f"SELECT count(*), count(DISTINCT seq_id) FROM read_parquet('{snap}/**/*.parquet')"
    ).fetchall()
    if not n == d == every:
        found.append(f"duckdb read {n} rows ({d} distinct) of {snap.name}, which lists {every}")
    n, d = pl.scan_parquet(f"{snap}/**/*.parquet").select(pl.len(), pl.col("seq_id").n_unique()).collect().row(0)
    if not n == d == every:
        found.append(f"polars read {n} rows ({d} distinct) of {snap.name}, which lists {every}")
    return found


class Reader(threading.Thread):
    """Loops read_once over OUT until stopped; counts reads and every read that was not whole."""

    def __init__(self, out: Path):
        super().__init__(daemon=True)
        self.out, self.stop, self.reads, self.bad = out, threading.Event(), 0, []

    def run(self) -> None:
        while not self.stop.is_set():
            if not (self.out / "CURRENT").is_file():
                time.sleep(0.01)  # nothing published yet: not a read
                continue
            try:
                self.bad += read_once(self.out)
            except Exception as e:  # a missing file or a refused read mid-rebuild breaks the contract too
                self.bad.append(f"{type(e).__name__}: {str(e)[:200]}")
            self.reads += 1


def round_(k: int, world: World, out: Path, rng: random.Random, tally: dict) -> list[str]:
    """One round; returns its problems."""
    from animgan.cli import main as cli_main
    from animgan.pipeline.build import build
    from animgan.schemas import manifest as mf

    problems = []
    world.change(rng.randint(1, 3))
    stages = "negatives" if rng.random() < 0.3 else "none"
    workers = rng.choice((1, 2))
    action = rng.choice(("plain", "rewrite", "kill", "interrupt", "race"))
    tally[action] += 1
    reader = Reader(out)
    reader.start()
    p = start(world.root, out, stages, workers)
    stop = threading.Event()
    mutator = None
    if action == "rewrite":

        def mutate():
            while not stop.is_set():
                world.rewrite()
                tally["rewrites_during"] += 1
                time.sleep(rng.uniform(0.05, 0.3))

        mutator = threading.Thread(target=mutate)
        mutator.start()
    elif action in ("kill", "interrupt"):
        time.sleep(rng.uniform(0.3, 4.0))
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL if action == "kill" else signal.SIGINT)
            tally["kills" if action == "kill" else "interrupts"] += 1
    rq = None
    if action == "race":
        time.sleep(rng.uniform(0.0, 1.5))
        q = start(world.root, out, stages, workers, wait=rng.random() < 0.5)
        rq, err = finish(q)
        tally["races"] += 1
        if rq not in (0, 75):
            problems.append(f"round {k}: racing build exited {rq}: {err.strip()[-300:]}")
        if "Traceback" in err:
            problems.append(f"round {k}: racing build printed a traceback")
    rc_, err = finish(p)
    if action == "race":
        # whichever of the two reached the lock second is refused (75) unless it waits: never both
        tally["race_refused"] += (rc_ == 75) + (rq == 75)
        if rc_ == 75 and rq == 75:
            problems.append(f"round {k}: both racing builds were refused")
    stop.set()
    reader.stop.set()
    reader.join()
    tally["reads"] += reader.reads
    tally["mixed_reads"] += len(reader.bad)
    problems += [f"round {k}: reader during a {action} build: {b}" for b in reader.bad[:3]]
    if mutator is not None:
        mutator.join()
    if "Traceback" in err:
        problems.append(f"round {k}: {action} build printed a traceback: {err.strip()[-300:]}")
    # -2: SIGINT before the interpreter set its handlers (the first milliseconds): nothing was done
    expected = {"plain": (0,), "rewrite": (0,), "race": (0, 75), "kill": (0, -9), "interrupt": (0, 130, -2)}[action]
    if rc_ not in expected:
        problems.append(f"round {k}: {action} build exited {rc_}: {err.strip()[-300:]}")
    # the world is quiet now: the same build once more, then what a user checks
    build([world.root], out, progress=False, workers=workers)
    if stages != "none":
        from animgan.pipeline.stages import StageSettings, run_stages

        run_stages(out, StageSettings(embedding_epochs=1), progress=False, only=["negatives"])
    with open(os.devnull, "w") as devnull:
        saved = sys.stdout, sys.stderr
        sys.stdout = sys.stderr = devnull
        try:
            valid = cli_main(["validate", str(out), "--allow-empty"])
        finally:
            sys.stdout, sys.stderr = saved
    if valid != 0:
        problems.append(f"round {k}: validate failed after a {action} build")
    fresh = out.parent / "fresh"
    shutil.rmtree(fresh, ignore_errors=True)
    build([world.root], fresh, progress=False, workers=1)
    got = [s["sha256"] for s in mf.load(out)["shards"]]
    want = [s["sha256"] for s in mf.load(fresh)["shards"]]
    if got != want:
        tally["mismatches"] += 1
        problems.append(f"round {k}: shards differ from a fresh build after a {action} build")
    neg = mf.snapshot(out) / "negatives"
    if neg.is_dir() and mf.stage_ingest(neg) != mf.ingest_id(mf.load(out)):
        problems.append(f"round {k}: negatives/ made from another ingest set")
    left = [str(f) for f in out.rglob("*.tmp")]
    if left:
        problems.append(f"round {k}: temporaries left: {left[:3]}")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    tally = {
        k: 0
        for k in (
            "plain",
            "rewrite",
            "kill",
            "interrupt",
            "race",
            "kills",
            "interrupts",
            "races",
            "race_refused",
            "rewrites_during",
            "mismatches",
            "reads",
            "mixed_reads",
        )
    }
    problems: list[str] = []
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="animgan-soak-") as d:
        work = Path(d)
        world = World(work / "in", library(work), rng)
        out = work / "out"
        for k in range(a.rounds):
            found = round_(k, world, out, rng, tally)
            problems += found
            for p in found:
                print(f"  PROBLEM {p}", flush=True)
            if (k + 1) % 20 == 0:
                print(f"soak: {k + 1} rounds, {len(problems)} problem(s), {time.monotonic() - t0:.0f} s", flush=True)
    res = {"rounds": a.rounds, **tally, "problems": len(problems), "seconds": round(time.monotonic() - t0, 1)}
    print(
        f"soak: {a.rounds} rounds ({tally['plain']} plain, {tally['rewrite']} with {tally['rewrites_during']} "
        f"rewrites during the build, {tally['kills']} SIGKILLs, {tally['interrupts']} SIGINTs, {tally['races']} "
        f"races in which {tally['race_refused']} builds were refused with 75); readers during the builds: "
        f"{tally['reads']} reads, {tally['mixed_reads']} not one whole generation; mismatches with a fresh "
        f"build: {tally['mismatches']}; problems: {len(problems)}; {res['seconds']} s"
    )
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({**res, "problem_list": problems}, indent=1))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
