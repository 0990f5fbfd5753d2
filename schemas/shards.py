"""The shard contract: the versioned Arrow schema of a clip row, and its validator.

One row per clip.  `rotations` is a list of frames, each 84 float32 (21 joints x w, x, y, z);
`root_position` a list of frames of 3 float32; `joint_positions` a list of frames of 63 float32
(21 joints x, y, z world positions from the canonical forward kinematics).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from animgan.core import skeleton as sk

# 2.0.0: the clip-lineage column `parents` is `derived_from` (it read like the skeleton's parent
# joints); the frame rate is a build setting (`--fps`), recorded in the schema metadata.
SCHEMA_VERSION = "2.0.0"
KINDS = ("real", "augmented", "negative")
SPLITS = ("train", "val", "test")
DEFAULT_FPS = 5.0  # the method's rate
MAX_FRAMES = 300  # the method's clip length (the default of --max-frames)
RENAMED = {"parents": "derived_from"}  # old column -> new (schema 1 -> 2)
NORM_TOL = 1e-3

_frames = lambda width: pa.list_(pa.list_(pa.float32(), width))  # noqa: E731

FIELDS: list[tuple[str, pa.DataType, bool, str]] = [
    ("seq_id", pa.string(), False, "stable id: the same input gives the same id"),
    ("source", pa.string(), False, "adapter that read the file"),
    ("dataset", pa.string(), False, "collection the file belongs to"),
    ("source_path", pa.string(), False, "input path relative to its input root (the root's name first)"),
    ("source_sha256", pa.string(), False, "SHA-256 of the input file"),
    ("start_time", pa.float64(), False, "seconds into the source take"),
    ("source_fps", pa.float64(), False, "frame rate of the source"),
    ("fps", pa.float64(), False, "the data set's frame rate (the build's --fps, 5 by default)"),
    ("n_frames", pa.int32(), False, "frames in this clip (1..the build's --max-frames, 300 by default)"),
    ("rotations", _frames(84), False, "n_frames x 21 x 4 local unit quaternions (w, x, y, z)"),
    ("root_position", _frames(3), False, "n_frames x 3 hips position, metres"),
    ("joint_positions", _frames(63), False, "n_frames x 21 x 3 world joint positions, metres"),
    ("label", pa.string(), True, "action / content label"),
    ("style", pa.string(), True, "style label"),
    ("subject", pa.string(), True, "performer id"),
    ("split", pa.string(), False, "train / val / test, take-disjoint"),
    ("kind", pa.string(), False, "real / augmented / negative"),
    ("derived_from", pa.list_(pa.string()), False, "seq_ids of the clips this clip was made from (empty if real)"),
    ("operator", pa.string(), True, "augmentation / negative operator"),
    ("clip_index", pa.int32(), False, "index of this clip within its take"),
    ("n_clips_in_take", pa.int32(), False, "clips the take was cut into"),
    ("track", pa.int32(), False, "person index within the source file"),
    ("group_id", pa.string(), True, "shared by the people of one interaction"),
    ("text", pa.list_(pa.string()), False, "natural-language descriptions"),
    ("tags", pa.list_(pa.string()), False, "free tags"),
    ("meta_json", pa.string(), False, "adapter metadata as a JSON object"),
]


@functools.lru_cache(maxsize=16)
def schema_for(fps: float = DEFAULT_FPS) -> pa.Schema:
    """The shard schema of a data set built at `fps`: "skeleton" holds the joint names (readers
    since 1.0), "animgan_skeleton" everything FK needs and the frame rate.  Cached: a build
    asks once per input (0.4 ms a time) and a pa.Schema is immutable."""
    return pa.schema(
        [pa.field(n, t, nullable=nullable, metadata={"doc": doc}) for n, t, nullable, doc in FIELDS],
        metadata={
            "animgan_schema_version": SCHEMA_VERSION,
            "skeleton": json.dumps(list(sk.JOINTS)),
            "animgan_skeleton": json.dumps(sk.describe(fps)),
        },
    )


SCHEMA = schema_for(DEFAULT_FPS)


def schema_fps(schema: pa.Schema) -> float | None:
    """The frame rate a table's schema metadata records, or None."""
    try:
        fps = json.loads((schema.metadata or {})[b"animgan_skeleton"])["fps"]
    except (KeyError, TypeError, ValueError):
        return None
    return float(fps) if isinstance(fps, (int, float)) and not isinstance(fps, bool) and fps > 0 else None


def renamed_columns(names: list[str]) -> list[str]:
    """A sentence for each column of an older schema that this one renamed ([] when none)."""
    return [
        f"column {old!r} is {new!r} since shard schema 2.0"
        for old, new in RENAMED.items()
        if old in names and new not in names
    ]


REQUIRED = [n for n, _, nullable, _ in FIELDS if not nullable]


@dataclass
class Problem:
    seq_id: str | None
    row: int
    reason: str

    def __str__(self) -> str:
        return f"row {self.row} ({self.seq_id}): {self.reason}"


def frames_array(column: pa.ChunkedArray | pa.Array, row: int, width: int) -> np.ndarray:
    """One row of a list<list<float32, width>> column as (n_frames, width) float32."""
    arr = column.chunk(0) if isinstance(column, pa.ChunkedArray) and column.num_chunks == 1 else column
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    item = arr[row].values
    return item.flatten().to_numpy(zero_copy_only=False).reshape(-1, width)


def validate_table(table: pa.Table, fps: float | None = None, max_frames: int = MAX_FRAMES) -> list[Problem]:
    """Every reason a table breaks the contract (empty list = valid).  `fps`: the data set's
    rate (None: what the table's schema metadata records, else the default); `max_frames`: the
    build's clip length limit (the manifest's settings)."""
    problems: list[Problem] = []
    have = set(table.column_names)  # the property builds a new list on every access
    missing = [f.name for f in SCHEMA if f.name not in have]
    if missing:
        old = renamed_columns(list(have))
        return [
            Problem(
                None,
                -1,
                f"missing columns: {', '.join(missing)}"
                + (f" ({'; '.join(old)}: rebuild with this animgan)" if old else ""),
            )
        ]
    fps = float(fps) if fps is not None else (schema_fps(table.schema) or DEFAULT_FPS)
    for f in SCHEMA:
        got = table.schema.field(f.name).type
        if got != f.type:
            problems.append(Problem(None, -1, f"column {f.name} has type {got}, expected {f.type}"))
    if problems:
        return problems
    cols = {name: table.column(name).combine_chunks() for name in table.column_names}
    n = table.num_rows
    ids = cols["seq_id"].to_pylist()
    seen: set[str] = set()
    rot_lists, root_lists, jp_lists = cols["rotations"], cols["root_position"], cols["joint_positions"]
    for r in range(n):
        sid = ids[r]

        def bad(reason, r=r, sid=sid):
            problems.append(Problem(sid, r, reason))

        for name in REQUIRED:
            if not cols[name][r].is_valid:
                bad(f"{name} is null")
        if sid in seen:
            bad("duplicate seq_id")
        seen.add(sid)
        nf = cols["n_frames"][r].as_py()
        if nf is None or not 1 <= nf <= max_frames:
            bad(f"n_frames {nf} outside 1..{max_frames}")
            continue
        if cols["fps"][r].as_py() != fps:
            bad(f"fps {cols['fps'][r].as_py():g} is not the data set's {fps:g}")
        if cols["split"][r].as_py() not in SPLITS:
            bad(f"split {cols['split'][r].as_py()!r} not one of {SPLITS}")
        kind = cols["kind"][r].as_py()
        if kind not in KINDS:
            bad(f"kind {kind!r} not one of {KINDS}")
        parents = cols["derived_from"][r].as_py() or []
        if kind == "real" and parents:
            bad("a real clip is derived_from other clips")
        if kind in ("augmented", "negative") and not parents:
            bad(f"an {kind} clip has no derived_from (the clips it was made from)")
        if kind in ("augmented", "negative") and not cols["operator"][r].as_py():
            bad(f"an {kind} clip has no operator")
        try:
            rot = frames_array(rot_lists, r, 84).reshape(-1, sk.N_JOINTS, 4)
            root = frames_array(root_lists, r, 3)
            jp = frames_array(jp_lists, r, 63)
        except (ValueError, pa.ArrowInvalid) as e:
            bad(f"malformed frame arrays: {e}")
            continue
        if len(rot) != nf or len(root) != nf or len(jp) != nf:
            bad(f"frame arrays have {len(rot)}/{len(root)}/{len(jp)} frames, n_frames says {nf}")
            continue
        if not (np.isfinite(rot).all() and np.isfinite(root).all() and np.isfinite(jp).all()):
            bad("non-finite values")
            continue
        norms = np.linalg.norm(rot, axis=-1)
        if np.abs(norms - 1).max() > NORM_TOL:
            bad(f"quaternion norm off by {np.abs(norms - 1).max():.2e}")
        if nf > 1 and (np.sum(rot[1:] * rot[:-1], axis=-1) < 0).any():
            bad("quaternion sign flip between frames (not sign-continuous)")
        try:
            meta = json.loads(cols["meta_json"][r].as_py())
            if not isinstance(meta, dict):
                bad("meta_json is not a JSON object")
        except (TypeError, json.JSONDecodeError):
            bad("meta_json is not JSON")
    return problems


def check_positions(table: pa.Table, atol: float = 2e-3) -> list[Problem]:
    """joint_positions must equal the forward kinematics of rotations + root_position."""
    from animgan.ops.kinematics import forward_kinematics

    out = []
    cols = {c: table.column(c).combine_chunks() for c in ("seq_id", "rotations", "root_position", "joint_positions")}
    for r in range(table.num_rows):
        rot = frames_array(cols["rotations"], r, 84).reshape(-1, sk.N_JOINTS, 4)
        root = frames_array(cols["root_position"], r, 3)
        jp = frames_array(cols["joint_positions"], r, 63).reshape(-1, sk.N_JOINTS, 3)
        err = np.abs(forward_kinematics(rot, root) - jp).max()
        if err > atol:
            out.append(Problem(cols["seq_id"][r].as_py(), r, f"joint_positions differ from FK by {err:.4f} m"))
    return out
