"""`python -m benchmarks.embedding_floor OUT [--config "epochs=300, hidden=256"]...`: how much of a
reference the pose embedding alone keeps, for embedding settings to choose from.

For each configuration (`pipeline.embedding.EmbeddingConfig` fields; none: the defaults) a pose
embedding is trained on OUT's train-split poses (val for its report), and the first `--refs` test
clips are encoded and decoded and compared with themselves on hip-relative FK positions
(`model.novelty.distance`, per body part too).  That distance is the floor under any generator
conditioned on the codes alone (issue 33: STC-GAN's samples were 9.0 cm from their references,
the default embedding alone 5.8 cm, hands 13.6 cm).  Prints one line per configuration.
"""

from __future__ import annotations

import argparse
import ast
import tempfile
import time
from pathlib import Path

import numpy as np

import animgan.data as ad
from animgan.model import novelty as nv
from animgan.pipeline import embedding as emb


def _config(text: str) -> emb.EmbeddingConfig:
    """'epochs=300, hidden=256' -> EmbeddingConfig(epochs=300, hidden=256) (literals only)."""
    fields = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, _, value = part.partition("=")
        fields[key.strip()] = ast.literal_eval(value.strip())
    return emb.EmbeddingConfig(**fields)


def _poses(snap: Path, split: str) -> np.ndarray:
    t = ad.load(snap, split=split, columns=["rotations"])
    rows = [np.asarray(r, np.float32).reshape(-1, 21, 4) for r in t.column("rotations").to_pylist()]
    return emb.canonical_hemisphere(np.concatenate(rows)).reshape(-1, 84)


def floor(embedder: emb.Embedder, refs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, dict[str, float]]:
    """Mean distance (m) of the references to their own encoding-decoding, and per body part."""
    d, parts = [], []
    for rot, root in refs:
        rec = embedder.run(rot)[1].reshape(-1, 21, 4).astype(np.float64)
        rec /= np.maximum(np.linalg.norm(rec, axis=-1, keepdims=True), 1e-9)
        a, b = nv.hip_relative(rec, root), nv.hip_relative(rot, root)
        d.append(nv.distance(a, b))
        parts.append(nv.part_errors(a, b))
    return float(np.mean(d)), {k: float(np.mean([p[k] for p in parts])) for k in nv.PARTS}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="a built data set")
    ap.add_argument("--config", action="append", default=[], help="EmbeddingConfig fields (repeatable)")
    ap.add_argument("--refs", type=int, default=60, help="test clips compared")
    a = ap.parse_args(argv)
    snap = ad.snapshot(a.out)
    train, val = _poses(snap, "train"), _poses(snap, "val")
    t = ad.load(snap, split="test", columns=["rotations", "root_position"])
    refs = [
        (np.asarray(r, np.float64).reshape(-1, 21, 4), np.asarray(p, np.float64).reshape(-1, 3))
        for r, p in zip(t.column("rotations").to_pylist()[: a.refs], t.column("root_position").to_pylist()[: a.refs])
    ]
    print(f"{snap}: {len(train)} train poses, {len(refs)} test references")
    for text in a.config or [""]:
        cfg = _config(text)
        t0 = time.time()
        with tempfile.TemporaryDirectory() as d:
            rep = emb.train(train, val, Path(d), cfg)
            dist, parts = floor(emb.Embedder(Path(d) / "pose_embedding.onnx"), refs)
        shown = ", ".join(f"{k} {v * 100:.1f}" for k, v in parts.items())
        print(
            f"{text or 'defaults'}: val angle error {rep.val_angle_error_deg:.2f} deg; the references' own "
            f"encoding is {dist * 100:.1f} cm from them ({shown} cm); {time.time() - t0:.0f} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
