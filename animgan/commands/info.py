"""`animgan info`: summarise a built data set."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")
    p.add_argument("--json", action="store_true")


def run(a: argparse.Namespace) -> int:
    from animgan.schemas import manifest as mf

    out = mf.snapshot(Path(a.out))
    m = mf.load(out)
    t = mf.read_table(out, columns=["dataset", "split", "kind", "n_frames", "label", "source"])
    d = t.to_pydict()
    frames = sum(d["n_frames"])
    info = {
        "schema_version": m["schema_version"],
        "shards": len(m["shards"]),
        "clips": t.num_rows,
        "fps": mf.rate(m)[0],
        "max_frames": mf.rate(m)[1],
        "frames": frames,
        "hours": round(frames / mf.rate(m)[0] / 3600, 3),
        "by_source": dict(Counter(d["source"])),
        "by_dataset": dict(Counter(d["dataset"])),
        "by_split": dict(Counter(d["split"])),
        "by_kind": dict(Counter(d["kind"])),
        "labels": len(set(x for x in d["label"] if x)),
        "inputs": m.get("totals", {}),
    }
    if a.json:
        print(json.dumps(info, indent=2))
    else:
        for k, v in info.items():
            print(f"{k:>15}: {v}")
    return 0
