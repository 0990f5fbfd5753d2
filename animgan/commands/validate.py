"""`animgan validate`: check the shards and stage outputs of a build against the schema."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from animgan.commands import existing_folder


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")
    p.add_argument("--fk", action="store_true", help="also check joint_positions against FK")
    p.add_argument("--allow-empty", action="store_true", help="an empty data set is valid")


def run(a: argparse.Namespace) -> int:
    """The ingest shards and every stage's shard set (augmented, negatives) beside them."""
    from animgan.schemas import manifest as mf
    from animgan.schemas.shards import check_positions, validate_table

    root = Path(a.out)
    existing_folder(root, "data set folder")
    try:
        out = mf.snapshot(root)  # one generation, whatever a build does meanwhile
        sets = [out] + [out / s for s in ("augmented", "negatives") if (out / s / mf.MANIFEST).is_file()]
        fps, max_frames = mf.rate(mf.load(out))  # the build's settings, not the defaults
    except mf.ManifestError as e:
        print(f"invalid: {e}", file=sys.stderr)
        return 1
    bad = 0
    ids: set[str] = set()
    for folder in sets:
        try:
            table = mf.read_table(folder) if folder == out else mf.read_stage_table(out, folder)
        except mf.ManifestError as e:
            print(f"invalid: {e}", file=sys.stderr)
            return 1
        problems = validate_table(table, fps, max_frames)
        if not problems and a.fk:
            problems = check_positions(table)
        dup = ids & set(table.column("seq_id").to_pylist())
        if dup:
            print(f"invalid: {folder}: {len(dup)} seq_id(s) also in another shard set", file=sys.stderr)
            bad += 1
        ids |= set(table.column("seq_id").to_pylist())
        for p in problems[:200]:
            print(f"invalid: {folder.name}: {p}", file=sys.stderr)
        if problems:
            print(f"{len(problems)} problem(s) in {table.num_rows} rows of {folder}", file=sys.stderr)
            bad += 1
        elif folder == out and table.num_rows == 0 and not a.allow_empty:
            print("invalid: the data set has no clips", file=sys.stderr)
            bad += 1
        else:
            print(f"valid: {root if folder == out else root / folder.name}: {table.num_rows} rows")
    for sub in ("embedding", "main_joints"):  # stage outputs that are not shard sets
        if (out / sub).is_dir():
            try:
                mf.check_stage(out, out / sub)
            except mf.ManifestError as e:
                print(f"invalid: {e}", file=sys.stderr)
                bad += 1
    if out != root:
        print(f"(generation {out.name}, the one {root / mf.CURRENT} names)")
    return 1 if bad else 0
