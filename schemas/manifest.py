"""The manifest beside the shards: schema version, shard list with row counts and hashes, build
settings and input hashes.  Readers go through it, so a shard it does not list is never seen.

A build folder (OUT) holds complete generations of the data set, each in its own folder
(`OUT/.generations/g000007/`: manifest.json, shards/, the stage outputs, the card), and
`OUT/CURRENT`, one line naming the newest (replaced by rename, so it names one whole generation
at every instant).  `snapshot(OUT)` reads it once: every reader resolves OUT to one generation at
its start and reads only that folder, which a later build never changes (it writes a new one
and keeps the old for readers still on it; pipeline.outdir).  A folder with manifest.json and no
CURRENT (one generation, or a folder an older animgan built) is its own snapshot."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from animgan.core import skeleton as sk
from animgan.core.files import sha256_file
from animgan.schemas.shards import DEFAULT_FPS, MAX_FRAMES, SCHEMA, SCHEMA_VERSION, renamed_columns

MANIFEST = "manifest.json"
REPORT = "report.json"
CURRENT = "CURRENT"  # OUT/CURRENT: ".generations/<id>", the generation readers get
GENERATIONS = ".generations"
GENERATION_NAME = re.compile(r"g[0-9]{6}")
# The label map a build renamed labels and styles with (`--label-map`): {"path", "sha256",
# "label": {old: new}, "style": {old: new}, "renamed": {field: {old: clips}}}; null: none.
LABEL_MAP = "label_map"


class ManifestError(ValueError):
    pass


def snapshot(out: str | Path) -> Path:
    """The folder of the one generation a reader of `out` should read: OUT/.generations/<id>
    as OUT/CURRENT names it at this instant, or `out` itself when it has no CURRENT (a generation
    folder given directly, a folder an older animgan built).  Resolve once per read: two calls
    during a rebuild may name two generations, each complete."""
    out = Path(out)
    pointer = out / CURRENT
    try:
        text = pointer.read_bytes()[:256].decode("ascii", "replace").strip()
    except FileNotFoundError:
        if not out.exists() and (out.parent / CURRENT).is_file():
            return snapshot(out.parent) / out.name  # OUT/augmented: the current generation's
        return out
    except NotADirectoryError:
        return out  # `out` is a file: load() says what is wrong
    except OSError as e:
        raise ManifestError(f"{pointer}: unreadable: {e.strerror}") from None
    parent, _, name = text.partition("/")
    if parent != GENERATIONS or not GENERATION_NAME.fullmatch(name):
        raise ManifestError(f"{pointer}: does not name a generation of the data set ({text[:80]!r})")
    folder = out / GENERATIONS / name
    if not (folder / MANIFEST).is_file():
        raise ManifestError(f"{pointer}: names {folder}, which holds no manifest (damaged folder: rebuild it)")
    return folder


def generation(out: str | Path) -> str | None:
    """The id of the generation `out` serves now (None: a folder without generations)."""
    snap = snapshot(out)
    return snap.name if snap != Path(out) else None


def load(out: Path) -> dict:
    path = snapshot(out) / MANIFEST
    if not path.is_file():
        raise ManifestError(f"{path}: no manifest (not a built data set?)")
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ManifestError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(m, dict) or "shards" not in m:
        raise ManifestError(f"{path}: not an animgan manifest")
    major = str(m.get("schema_version", "0")).split(".")[0]
    if major != SCHEMA_VERSION.split(".")[0]:
        why = (
            " (2.0 renamed the clip-lineage column `parents` to `derived_from` and records the frame rate)"
            if major == "1"
            else ""
        )
        raise ManifestError(
            f"{path}: schema version {m.get('schema_version')} is not readable by "
            f"this animgan (schema {SCHEMA_VERSION}){why}; rebuild the folder with "
            "`animgan build` of this version"
        )
    problem = _shape_problem(m)
    if problem:
        raise ManifestError(f"{path}: malformed manifest: {problem}")
    return m


def _shape_problem(m: dict) -> str | None:
    """What is wrong with the manifest's structure (every reader indexes these fields)."""
    if not isinstance(m["shards"], list):
        return "'shards' is not a list"
    for k, s in enumerate(m["shards"]):
        if not isinstance(s, dict):
            return f"shard {k} is not an object"
        if not isinstance(s.get("path"), str) or not s["path"]:
            return f"shard {k} has no path"
        if not isinstance(s.get("rows"), int) or isinstance(s.get("rows"), bool) or s["rows"] < 0:
            return f"shard {k} ({s['path']}) has no row count"
        sha = s.get("sha256")
        if not (isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)):
            return f"shard {k} ({s['path']}) has no SHA-256"
    for key in ("totals", "settings"):
        if key in m and not isinstance(m[key], dict):
            return f"'{key}' is not an object"
    if "inputs" in m and not (isinstance(m["inputs"], list) and all(isinstance(i, dict) for i in m["inputs"])):
        return "'inputs' is not a list of objects"
    return None


def _positive(value, kind: type[float] | tuple[type[float], ...], default):
    return value if isinstance(value, kind) and not isinstance(value, bool) and value > 0 else default


def rate(manifest: dict) -> tuple[float, int]:
    """(fps, max_frames) the data set was built with: its settings, as validator, trainer,
    evaluation and export read them (the method's 5 fps and 300 frames when not recorded)."""
    recorded = manifest.get("settings")
    settings: dict = recorded if isinstance(recorded, dict) else {}
    fps = _positive(settings.get("fps"), (int, float), None)
    if fps is None and isinstance(manifest.get("skeleton"), dict):
        fps = _positive(manifest["skeleton"].get("fps"), (int, float), None)
    return float(fps or DEFAULT_FPS), _positive(settings.get("max_frames"), int, MAX_FRAMES)


def skeleton(manifest: dict) -> dict:
    """The skeleton the data set is expressed on, as the manifest records it (what every shard's
    metadata holds), else the canonical one at the data set's rate."""
    recorded = manifest.get("skeleton")
    return recorded if isinstance(recorded, dict) else sk.describe(rate(manifest)[0])


def label_map(manifest: dict) -> dict | None:
    """The label map the data set was built with (LABEL_MAP), None when none (or none recorded:
    a build before --label-map, or a malformed record)."""
    rec = manifest.get(LABEL_MAP)
    return rec if isinstance(rec, dict) and isinstance(rec.get("renamed", {}), dict) else None


def ingest_id(manifest: dict) -> str:
    """The identity of an ingest shard set: what every stage output records it was made from."""
    return hashlib.sha256(json.dumps([s["sha256"] for s in manifest["shards"]]).encode()).hexdigest()


STAGE_RECORD = "stage.json"


def stage_ingest(folder: Path) -> str | None:
    """The ingest set a stage output says it was made from (its shard manifest, else its
    stage.json); None when it records none (made before stages recorded it) or is unreadable."""
    for name in (MANIFEST, STAGE_RECORD):
        f = Path(folder) / name
        try:
            rec = json.loads(f.read_text()) if f.is_file() else None
        except (OSError, ValueError):
            rec = None
        if isinstance(rec, dict) and isinstance(rec.get("ingest"), str):
            return rec["ingest"]
    return None


def _stage_of(out: Path, folder: Path) -> tuple[Path, Path]:
    """(snapshot(out), the stage folder in it): `OUT/augmented` given for a build folder is the
    current generation's `augmented`."""
    snap = snapshot(out)
    if snap != Path(out) and Path(folder).parent == Path(out):
        folder = snap / Path(folder).name
    return snap, Path(folder)


def check_stage(out: Path, folder: Path) -> None:
    """Refuse a stage output that was not made from OUT's current ingest shards (stale after the
    inputs changed, or from a build killed between ingest and stages).  `folder` is read as
    given: resolve both through one snapshot() first."""
    snap, folder = _stage_of(out, folder)
    want = ingest_id(load(snap))
    got = stage_ingest(folder)
    if got is None:
        raise ManifestError(
            f"{folder}: records no ingest shard set (made by an older animgan, or not by a build); "
            "rerun `animgan build` with its stages"
        )
    if got != want:
        raise ManifestError(
            f"{folder}: made from other ingest shards than {snap / MANIFEST} lists (stale: "
            "the inputs changed since the stage ran); rerun `animgan build` with its stages"
        )


def read_stage_table(out: Path, folder: Path, verify: bool = True, columns: list[str] | None = None) -> pa.Table:
    """A stage's shard set (augmented, negatives), refused when stale against OUT's ingest set.
    `out` and `folder` are of one snapshot (`folder` = snapshot(OUT) / "augmented")."""
    snap, folder = _stage_of(out, folder)
    check_stage(snap, folder)
    return read_table(folder, verify=verify, columns=columns)


def shard_paths(out: Path, manifest: dict | None = None) -> list[Path]:
    """The shard files `manifest` (else out's own) lists, each checked to lie inside the folder;
    `out` is a snapshot (one generation) when `manifest` is given."""
    out = (Path(out) if manifest is not None else snapshot(out)).resolve()
    m = manifest or load(out)
    paths = []
    for s in m["shards"]:
        p = (out / s["path"]).resolve()
        if out not in p.parents:
            raise ManifestError(f"{out / MANIFEST}: shard path {s['path']!r} leaves the data set folder")
        paths.append(p)
    return paths


def read_table(out: Path, verify: bool = True, columns: list[str] | None = None) -> pa.Table:
    """All shards as one table, each checked against the manifest's hash and row count.

    A matching hash says only that the shard is the one the manifest lists, not that it is safe
    to decode: a tampered shard (manifest fixed up to match) of 874 KB decoded into 1.6 GB before
    the schema check saw it.  So the Parquet footer is checked first, cheaply: schema, row count,
    and the bytes it decodes to against a bound per row."""
    out = snapshot(out)  # one generation for the manifest and every shard
    m = load(out)
    frames = rate(m)[1]
    # A row holds at most `frames` frames of 150 float32 (84 rotation + 3 root + 63 joint position
    # values), x2 headroom (list offsets, levels), + 1 MiB for its text columns (labels, meta_json).
    per_row = frames * 150 * 4 * 2 + 2**20
    # bytes a value of each Parquet physical type decodes to (BYTE_ARRAY: its offset; the bytes
    # themselves are in the chunk's uncompressed size)
    width = {"BOOLEAN": 1, "INT32": 4, "FLOAT": 4, "INT64": 8, "DOUBLE": 8, "INT96": 12, "BYTE_ARRAY": 4}
    want = SCHEMA if columns is None else pa.schema([SCHEMA.field(c) for c in columns])
    tables = []
    for s, p in zip(m["shards"], shard_paths(out, m)):
        if not p.is_file():
            raise ManifestError(f"{p}: listed in the manifest but missing (damaged folder: rebuild it)")
        if verify and sha256_file(p) != s["sha256"]:
            raise ManifestError(f"{p}: content does not match the manifest's SHA-256 (corrupted or modified)")
        try:
            with pq.ParquetFile(p) as pf:
                schema, meta = pf.schema_arrow, pf.metadata
        except (pa.ArrowInvalid, OSError) as e:
            raise ManifestError(f"{p}: unreadable Parquet: {e}") from None
        have = schema if columns is None else pa.schema([schema.field(c) for c in columns if c in schema.names])
        if not have.equals(want, check_metadata=False):
            old = renamed_columns(schema.names)
            raise ManifestError(
                f"{p}: columns or types differ from shard schema {SCHEMA_VERSION} "
                + (f"({'; '.join(old)}: rebuild with this animgan)" if old else "(wrong or tampered shard)")
            )
        if meta.num_rows != s["rows"]:
            raise ManifestError(f"{p}: {meta.num_rows} rows, manifest says {s['rows']}")
        # Decoded size per column chunk: its uncompressed size, or its value count x value width
        # when larger (dictionary / RLE pages: 672 MB of zeros declare 12 MB uncompressed).
        chunks = (meta.row_group(g).column(k) for g in range(meta.num_row_groups) for k in range(meta.num_columns))
        size = sum(max(c.total_uncompressed_size, c.num_values * width.get(c.physical_type, 1)) for c in chunks)
        if size > s["rows"] * per_row:
            raise ManifestError(
                f"{p}: decodes to {size} bytes, over the bound of {s['rows'] * per_row} for "
                f"{s['rows']} rows (wrong or tampered shard)"
            )
        try:
            with pq.ParquetFile(p) as pf:  # not pq.read_table: its dataset layer imports pandas (0.3 s)
                t = pf.read(columns=columns)
        except (pa.ArrowInvalid, OSError) as e:
            raise ManifestError(f"{p}: unreadable Parquet: {e}") from None
        if t.num_rows != s["rows"]:
            raise ManifestError(f"{p}: {t.num_rows} rows, manifest says {s['rows']}")
        if not t.schema.equals(want, check_metadata=False):
            raise ManifestError(
                f"{p}: columns or types differ from shard schema {SCHEMA_VERSION} (wrong or tampered shard)"
            )
        tables.append(t)
    if not tables:
        return SCHEMA.empty_table() if columns is None else SCHEMA.empty_table().select(columns)
    return pa.concat_tables(tables)
