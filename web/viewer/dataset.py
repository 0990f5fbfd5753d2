"""What the viewer reads of one build: its shard sets (the ingest shards and the stage outputs
made from them), each shard checked against its manifest's size and row count, the data set's
rate and settings, and the inputs the build read (content hash -> the paths as given), which is
all a clip's source can be found again by."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from animgan.schemas import manifest as mf

# the stage outputs whose shards hold clips, in the order a seq_id seen twice is kept (first wins)
STAGE_SETS = ("augmented", "negatives")


class NotABuild(ValueError):
    """OUT is not a build the viewer can show (no manifest, another schema, damaged shards)."""


@dataclass(frozen=True)
class ShardSet:
    name: str  # "shards" (ingest), "augmented", "negatives"
    files: tuple[Path, ...]
    rows: int


@dataclass(frozen=True)
class Input:
    """One input file the build read, as its manifest records it."""

    path: str  # as given to the build (absolute, or relative to where it ran)
    adapter: str
    status: str  # "ok" or "duplicate" (byte-identical to an ok one: the same take)


@dataclass(frozen=True)
class Build:
    out: Path  # the generation's folder (schemas.manifest.snapshot)
    manifest: dict
    fps: float
    sets: tuple[ShardSet, ...]
    skipped: tuple[str, ...] = ()  # stage sets left out, each with the reason
    inputs: dict[str, tuple[Input, ...]] = field(default_factory=dict)  # content hash -> inputs
    generation: str | None = None  # its id (None: a folder without generations)

    @property
    def files(self) -> list[Path]:
        return [f for s in self.sets for f in s.files]

    @property
    def settings(self) -> dict:
        s = self.manifest.get("settings")
        return s if isinstance(s, dict) else {}

    @property
    def roots(self) -> list[str]:
        roots = self.settings.get("roots")
        return [r for r in roots if isinstance(r, str)] if isinstance(roots, list) else []


def check_shards(folder: Path, manifest: dict) -> list[Path]:
    """The manifest's shard files, each present with the size and row count the manifest records.
    Footers only: hashing a large build's shards takes minutes (`animgan validate` does that)."""
    paths = mf.shard_paths(folder, manifest)  # refuses a path that leaves the folder
    for entry, p in zip(manifest["shards"], paths):
        if not p.is_file():
            raise NotABuild(f"{p}: listed in {folder / mf.MANIFEST} but missing")
        size = entry.get("bytes")
        if isinstance(size, int) and os.path.getsize(p) != size:
            raise NotABuild(f"{p}: {os.path.getsize(p)} bytes, the manifest says {size} (modified?)")
        try:
            rows = pq.ParquetFile(p).metadata.num_rows
        except (pa.ArrowInvalid, OSError) as e:
            raise NotABuild(f"{p}: unreadable Parquet: {e}") from None
        if rows != entry["rows"]:
            raise NotABuild(f"{p}: {rows} rows, the manifest says {entry['rows']}")
    return paths


def _inputs(manifest: dict) -> dict[str, tuple[Input, ...]]:
    found: dict[str, list[Input]] = {}
    for rec in manifest.get("inputs") or []:
        sha, path, status = rec.get("sha256"), rec.get("path"), rec.get("status")
        if isinstance(sha, str) and sha and isinstance(path, str) and status in ("ok", "duplicate"):
            found.setdefault(sha, []).append(Input(path, str(rec.get("adapter") or ""), status))
    # the input whose clips are in the build first; its byte-identical copies after it
    return {k: tuple(sorted(v, key=lambda i: i.status != "ok")) for k, v in found.items()}


def open_build(out: str | Path) -> Build:
    """The build in `out`; NotABuild with the reason when it is none the viewer can show.  A stage
    set made from other ingest shards (stale) is left out and named in `skipped`."""
    root = Path(out)
    try:
        out = mf.snapshot(root)  # one generation; a later build writes another and keeps this one
        manifest = mf.load(out)
        sets = [ShardSet("shards", tuple(check_shards(out, manifest)), sum(s["rows"] for s in manifest["shards"]))]
    except mf.ManifestError as e:
        raise NotABuild(str(e)) from None
    skipped = []
    for name in STAGE_SETS:
        folder = out / name
        if not (folder / mf.MANIFEST).is_file():
            continue
        try:
            mf.check_stage(out, folder)
            stage = mf.load(folder)
            files = check_shards(folder, stage)
        except (mf.ManifestError, NotABuild) as e:
            skipped.append(f"{name}: {e}")
            continue
        sets.append(ShardSet(name, tuple(files), sum(s["rows"] for s in stage["shards"])))
    gen = out.name if out != root else None
    return Build(out, manifest, mf.rate(manifest)[0], tuple(sets), tuple(skipped), _inputs(manifest), gen)
