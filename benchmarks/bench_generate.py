"""Train step time and generation time per clip, STC-GAN and C-GAN at the default model size, on
the sample corpus (CPU).  The reference in the same run is the time to load a checkpoint and write
one BVH file (what generation costs besides the networks)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

COLUMNS = ["case", "seconds", "per_item_ms", "items"]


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
            dt = time.perf_counter() - t0
            rows.append(
                {
                    "case": f"{model}: train ({steps} steps, incl. setup)",
                    "seconds": round(dt, 2),
                    "per_item_ms": round(dt / steps * 1e3, 1),
                    "items": steps,
                }
            )
            t0 = time.perf_counter()
            generate(tmp / model, ref, n, tmp / f"gen_{model}", preview=False)
            dt = time.perf_counter() - t0
            rows.append(
                {
                    "case": f"{model}: generate {n} clips to BVH",
                    "seconds": round(dt, 2),
                    "per_item_ms": round(dt / n * 1e3, 1),
                    "items": n,
                }
            )
        t = mf.read_table(tmp / "ds", columns=["rotations", "root_position"])
        rot = frames_array(t.column("rotations"), 0, 84).reshape(-1, 21, 4)
        root = frames_array(t.column("root_position"), 0, 3)
        t0 = time.perf_counter()
        for i in range(n):
            bvh_format.write(tmp / f"ref_{i}.bvh", canonical_bvh.clip_to_bvh(rot, root))
        dt = time.perf_counter() - t0
        rows.append(
            {
                "case": "reference: write one BVH file",
                "seconds": round(dt, 3),
                "per_item_ms": round(dt / n * 1e3, 2),
                "items": n,
            }
        )
    return rows


def summarize(rows: list[dict]) -> dict:
    return {"lines": [f"{r['case']}: {r.get('per_item_ms')} ms each" for r in rows]}
