"""Train step time and generation time per clip, STC-GAN and C-GAN at the default model size, on
the sample corpus (CPU).  The reference in the same run is the time to load a checkpoint and write
one BVH file (what generation costs besides the networks)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

COLUMNS = ["case", "seconds", "per_item_ms", "items"]


def timed(case: str, t0: float, items: int, digits: int = 1) -> dict:
    """A row: the seconds since `t0` for `items` items, and per item."""
    dt = time.perf_counter() - t0
    return {
        "case": case,
        "seconds": round(dt, max(2, digits + 1)),
        "per_item_ms": round(dt / items * 1e3, digits),
        "items": items,
    }


def run(quick: bool) -> list[dict]:
    try:
        import torch  # noqa: F401
    except ImportError as e:
        return [{"case": "generate", "seconds": None, "seconds_error": f"torch not installed: {e}"}]
    from animgan.formats import bvh as bvh_format
    from animgan.model.generate import generate
    from animgan.model.train import train
    from animgan.ops import canonical_bvh
    from animgan.pipeline.build import build
    from animgan.pipeline.sample_corpus import write_corpus
    from animgan.pipeline.stages import StageSettings, run_stages
    from animgan.schemas import manifest as mf
    from animgan.schemas.shards import frames_array

    rows = []
    steps = 3 if quick else 10
    n = 5 if quick else 20
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_corpus(tmp / "in", seed=0, formats=["bvh"])
        build([tmp / "in"], tmp / "ds", progress=False, workers=1)
        run_stages(
            tmp / "ds", StageSettings(embedding_epochs=5), progress=False, only=["embedding", "augment", "negatives"]
        )
        ref = mf.read_table(tmp / "ds").column("seq_id")[0].as_py()
        for model in ("stc", "cgan"):
            t0 = time.perf_counter()
            train(
                tmp / "ds",
                tmp / model,
                model,
                epochs=1,
                seed=0,
                max_steps_per_epoch=steps,
                progress=False,
                threads=1,
                tensorboard=False,
            )
            rows.append(timed(f"{model}: train ({steps} steps, incl. setup)", t0, steps))
            t0 = time.perf_counter()
            generate(tmp / model, ref, n, tmp / f"gen_{model}", preview=False)
            rows.append(timed(f"{model}: generate {n} clips to BVH", t0, n))
        t = mf.read_table(tmp / "ds", columns=["rotations", "root_position"])
        rot = frames_array(t.column("rotations"), 0, 84).reshape(-1, 21, 4)
        root = frames_array(t.column("root_position"), 0, 3)
        t0 = time.perf_counter()
        for i in range(n):
            bvh_format.write(tmp / f"ref_{i}.bvh", canonical_bvh.clip_to_bvh(rot, root))
        rows.append(timed("reference: write one BVH file", t0, n, digits=2))
    return rows


def summarize(rows: list[dict]) -> dict:
    return {"lines": [f"{r['case']}: {r.get('per_item_ms')} ms each" for r in rows]}
