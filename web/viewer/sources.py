"""A clip's source take, found again and re-read as the build read it.

Only the inputs the build's manifest lists are ever opened, found by the clip's content hash
(never by a path from a request), and a file is read only when its content still hashes to what
the clip records: a source that is gone or changed is reported, not reviewed.  The read uses the
build's own read options (`--unit`, `--up`, `--joint-map`, ...: the manifest's settings) and its
adapter.  A BVH file is drawn with its whole rig (fingers and helper joints too), put into the
adapter's frame (metres, Y up) by the map that takes the rig's mapped joints onto the adapter's
body points; the other formats as the body points their adapter hands over.  Video and 2D
keypoint files are not re-read: that runs the pose models again (minutes)."""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from animgan.adapters.base import AdapterError, adapters, content_hash, is_file
from animgan.core import skeleton as sk
from animgan.ops import retarget
from animgan.pipeline.ingest import Settings
from animgan.web.viewer.dataset import Build
from animgan.web.viewer.review import CANONICAL_POINTS

NOT_REREAD = {"video": "video (it runs the pose models again)", "openpose": "2D keypoints (it runs the lifter again)"}
MAX_DRAWN_FRAMES = 3600  # a longer window is drawn at a fraction of its rate (the error still uses every frame)
FIT_TOLERANCE_M = 1e-4


class SourceUnavailable(Exception):
    """No faithful review can be shown; `kind`: gone, changed, unsupported, remapped, unreadable."""

    def __init__(self, kind: str, reason: str):
        self.kind = kind
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True)
class SourceTake:
    """A take as the adapter read it: body points and what is drawn, at the source's own times."""

    adapter: str
    path: Path  # read here, server-side only: never sent
    times: np.ndarray  # (F,) seconds from the take's first frame
    fps: float
    points: dict[str, np.ndarray]  # body points (F, 3), metres, Y up
    drawn: np.ndarray  # (F, P, 3) the rig's nodes (BVH) or the body points, same frame
    bones: tuple[tuple[int, int], ...]  # (point, parent point) into drawn's points
    rig: str  # in words: "BVH rig, 31 nodes"
    mapping: dict[str, str] | None = None  # canonical point -> rig joint (BVH)
    names: tuple[str, ...] = ()  # each drawn point's name (the rig's node or the body point)
    canonical: tuple[str | None, ...] = ()  # the canonical point each drawn point stands for (None: none)


def build_settings(build: Build) -> Settings:
    """The build's read settings as its manifest records them."""
    recorded = build.settings
    names = {f.name for f in dataclasses.fields(Settings)}
    return Settings(**{k: v for k, v in recorded.items() if k in names})


def find_source(build: Build, row: dict) -> tuple[Path, str]:
    """The file this clip was read from and its adapter's name: an input of the build whose
    content still has the clip's hash.  SourceUnavailable otherwise, saying why."""
    shown = row["source_path"]
    name = row["source"]
    if name in NOT_REREAD:
        raise SourceUnavailable("unsupported", f"{shown}: the review does not re-read {NOT_REREAD[name]}")
    adapter = adapters().get(name)
    if adapter is None:
        raise SourceUnavailable("unsupported", f"{shown}: no adapter {name!r} in this animgan")
    candidates = build.inputs.get(row["source_sha256"], ())
    if not candidates:
        raise SourceUnavailable("gone", f"{shown}: the build's manifest lists no input with this clip's content")
    problems, changed = [], False
    for rec in candidates:
        p = Path(rec.path)  # as given to the build: a relative one is relative to where it ran
        if not is_file(p):
            problems.append(f"{rec.path} is gone")
            continue
        try:  # the content hash the build named the take by (ingest.identify's rule)
            content = content_hash(adapter, p)
        except OSError as e:
            problems.append(f"{rec.path} cannot be read ({e.strerror or e})")
            continue
        if content != row["source_sha256"]:
            changed = True
            problems.append(
                f"{rec.path} has changed since the build read it (SHA-256 {content[:12]}..., the clip's {row['source_sha256'][:12]}...)"
            )
            continue
        return p, name
    raise SourceUnavailable("changed" if changed else "gone", f"{shown}: " + "; ".join(problems))


def point_bones(names: list[str]) -> tuple[tuple[int, int], ...]:
    """Bones between body points: each point to its nearest ancestor on the canonical skeleton
    that the source has (an end site's ancestor is its joint)."""
    at = {n: k for k, n in enumerate(names)}
    parent_of = {sk.JOINTS[j]: (sk.JOINTS[p] if p >= 0 else None) for j, p in enumerate(sk.PARENTS)}
    parent_of.update({sk.END_SITE_NAMES[sk.JOINTS[j]]: sk.JOINTS[j] for j in sk.END_SITES})
    out = []
    for n in names:
        up = parent_of.get(n)
        while up is not None and up not in at:
            up = parent_of.get(up)
        if up is not None:
            out.append((at[n], at[up]))
    return tuple(out)


def _bvh_take(path: Path, options: dict, recorded: dict) -> SourceTake:
    from animgan.adapters import bvh
    from animgan.ops import bvh_kinematics

    rec = bvh.read(path)
    user_map = bvh.load_user_map(options.get("joint_map"))
    points, info = bvh.body_points(rec, path, unit=options.get("unit"), user_map=user_map, up=options.get("up"))
    for key in ("joints", "unit", "up_axis"):
        if key in recorded and recorded[key] != info[key]:
            raise SourceUnavailable(
                "remapped",
                f"this animgan reads the file's rig differently from the build ({key}: built with "
                f"{recorded[key]!r}, now {info[key]!r}); rebuild to review it",
            )
    nodes = bvh.analyse_rig(rec, user_map).rmap.nodes  # the same (cached) analysis body_points used
    pos = bvh_kinematics.forward(rec, range(len(rec.names)))[0].transpose(1, 0, 2)  # (F, N, 3) file units
    # body_points only turns (up axis) and scales (unit) the rig: one linear map, fitted exactly
    src = np.concatenate([pos[:, i] for i in nodes.values()])
    dst = np.concatenate([points[n] for n in nodes])
    m = np.linalg.lstsq(src, dst, rcond=None)[0]
    drawn = pos @ m
    if np.abs(src @ m - dst).max() > FIT_TOLERANCE_M:
        raise SourceUnavailable("unreadable", f"{path.name}: the rig does not map linearly onto its body points")
    bones = tuple((i, p) for i, p in enumerate(rec.parents) if p >= 0)
    n_frames = rec.n_frames
    stands_for = {i: n for n, i in nodes.items()}
    return SourceTake(
        "bvh",
        path,
        np.arange(n_frames) * rec.frame_time,
        1.0 / rec.frame_time,
        points,
        drawn,
        bones,
        f"BVH rig, {sum(not e for e in rec.is_end)} joints",
        dict(info["joints"]),
        tuple(rec.names),
        tuple(stands_for.get(i) for i in range(len(rec.names))),
    )


def _adapter_take(path: Path, name: str, options: dict, track: int) -> SourceTake:
    for take in adapters()[name].read(path, **options):
        if take.provenance.track != track:
            continue
        times = np.asarray(take.times, dtype=np.float64)
        names = [n for n in CANONICAL_POINTS if n in take.points]
        drawn = np.stack([np.asarray(take.points[n], dtype=np.float64) for n in names], axis=1)
        return SourceTake(
            name,
            path,
            times - times[0],
            float(take.source_fps),
            {n: np.asarray(v, dtype=np.float64) for n, v in take.points.items()},
            drawn,
            point_bones(names),
            f"{name} body points, {len(names)}",
            names=tuple(names),
            canonical=tuple(names),
        )
    raise SourceUnavailable("unreadable", f"{path.name}: the file has no track {track} now")


def read_take(build: Build, row: dict, recorded_meta: dict) -> SourceTake:
    """Re-read the clip's source take with the build's options (SourceUnavailable: why not)."""
    path, name = find_source(build, row)
    options = build_settings(build).options()
    try:
        if name == "bvh":
            return _bvh_take(path, options, recorded_meta)
        return _adapter_take(path, name, options, int(row["track"]))
    except (AdapterError, ValueError, OSError) as e:
        raise SourceUnavailable("unreadable", f"{row['source_path']}: cannot be re-read: {e}") from None


def placement_roots(drawn: np.ndarray, bones: tuple[tuple[int, int], ...] | list) -> list[int]:
    """The rig roots that place the figure rather than belong to it, to leave out of the drawing.

    Some rigs put a root node at the scene's origin and move the hips below it (Bandai-Namco's
    `joint_Root` stays at the origin while the performer walks metres away).  Drawn as a bone,
    it is a stick across the floor, and it widens every box the player frames.  The rule: a root
    (a parent with no parent) whose bone to a child is longer than the figure is tall, or changes
    its length over the take by more than a tenth of that height, is no bone (a bone keeps its
    length): it is left out.  `drawn`: (F, P, 3) metres, Y up; `bones`: (point, parent)."""
    drawn = np.asarray(drawn, dtype=np.float64)
    has_parent = {c for c, _ in bones}
    roots = sorted({p for _, p in bones} - has_parent)
    body = [k for k in range(drawn.shape[1]) if k not in roots]
    if not roots or not body:
        return []
    height = float(np.median(np.ptp(drawn[:, body, 1], axis=1)))
    out = []
    for r in roots:
        lengths = [np.linalg.norm(drawn[:, c] - drawn[:, r], axis=-1) for c, p in bones if p == r]
        if any(L.max() > height or np.ptp(L) > 0.1 * height for L in lengths):
            out.append(r)
    return out


def leave_out(bones, n_points: int, drop: list[int]) -> tuple[list[int], list[tuple[int, int]]]:
    """The points kept (old indices) and the bones between them renumbered."""
    keep = [k for k in range(n_points) if k not in set(drop)]
    new = {k: i for i, k in enumerate(keep)}
    return keep, [(new[c], new[p]) for c, p in bones if c in new and p in new]


def leg_scale(take: SourceTake) -> float:
    """Canonical leg length / the source's, as the build scaled the root (ops.clips)."""
    return retarget.CANONICAL_LEG / retarget.leg_length(take.points)


def window(take: SourceTake, start: float, duration: float) -> tuple[np.ndarray, float]:
    """The source frames that cover the clip [start, start + duration], thinned to at most
    MAX_DRAWN_FRAMES: (frame indices, the rate they play at)."""
    step = 1.0 / take.fps
    idx = np.flatnonzero((take.times >= start - 0.5 * step) & (take.times <= start + duration + 0.5 * step))
    if not len(idx):
        idx = np.array([int(np.argmin(np.abs(take.times - start)))])
    stride = max(1, -(-len(idx) // MAX_DRAWN_FRAMES))
    return idx[::stride], take.fps / stride


class TakeCache:
    """The last few re-read takes (a long BVH takes a second to parse), by content and track."""

    def __init__(self, size: int = 4):
        self.size = size
        self.items: OrderedDict[tuple, SourceTake] = OrderedDict()
        self.lock = threading.Lock()

    def get(self, build: Build, row: dict, recorded_meta: dict) -> SourceTake:
        key = (row["source_sha256"], int(row["track"]))
        with self.lock:
            hit = self.items.get(key)
            if hit is not None:
                self.items.move_to_end(key)
        if hit is not None:
            # the file may have changed since it was cached: checked again (hash only, no parse)
            path, _ = find_source(build, row)
            if path == hit.path:
                return hit
        take = read_take(build, row, recorded_meta)
        with self.lock:
            self.items[key] = take
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return take
