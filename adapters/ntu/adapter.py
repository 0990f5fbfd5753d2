"""The NTU RGB+D adapter, registered as `ntu`: one `.skeleton` file -> one take per kept body and
gap-free stretch of tracked frames, with its labels and what the filters dropped."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from animgan.adapters.base import Adapter, AdapterError, Source, read_source, register
from animgan.adapters.ntu.denoise import Body, Dropped, denoise, group_bodies
from animgan.adapters.ntu.geometry import MAX_TILT_DEG, POINT_JOINTS, body_points, camera_to_world, estimate_up
from animgan.adapters.ntu.labels import NAME_RE, labels_for, missing_skeletons
from animgan.core.motion import Provenance, Take
from animgan.formats.ntu_skeleton import FPS, N_JOINTS, K, NtuFormatError, Skeleton, parse
from animgan.ops import clips as clipops
from animgan.ops import resample, retarget

MAX_BYTES = 512 * 1024**2  # NTU files are < 2 MB; refuse anything far larger before reading


def read(path: str | Path) -> Skeleton:
    return parse_source(read_source(path, limit=MAX_BYTES))


def parse_source(src: Source) -> Skeleton:
    try:
        return parse(src.text())
    except NtuFormatError as e:
        raise AdapterError(src.path, f"NTU skeleton: {e}") from None


# ------------------------------------------------------------------------------------- adapter
def _rule_summary(dropped: list[Dropped]) -> str:
    return "; ".join(d.message() for d in dropped)


def read_takes(path: str | Path, **_: object) -> Iterator[Take]:
    """The adapter entry point: one `.skeleton` file -> one take per kept body and gap-free stretch."""
    path = Path(path)
    m = NAME_RE.match(path.stem)
    if m and m.group(0) in missing_skeletons():
        raise AdapterError(
            path,
            f"listed in NTU's missing-skeleton samples ({m.group(0)}: missing or "
            "incomplete skeleton data, to be ignored per the NTU README)",
        )
    src = read_source(path, limit=MAX_BYTES)
    skel, sha = parse_source(src), src.sha256
    del src
    bodies, warnings = group_bodies(skel)
    kept, dropped = denoise(bodies)
    if not kept:
        raise AdapterError(path, f"every body was dropped as noise: {_rule_summary(dropped)}")
    warnings += [d.message() for d in dropped]
    lab = labels_for(path)
    warnings += lab["warnings"]
    up, how = estimate_up([b for b, _ in kept])
    R, tilt = camera_to_world(up)
    if abs(tilt) > MAX_TILT_DEG:
        warnings.append(
            f"up estimate {tilt:.0f} degrees from the camera's Y ({how}) is not a camera pitch; camera axes kept"
        )
        R, how, tilt = np.eye(3), "camera", 0.0
    # the shortest stretch the clip stage accepts: MIN_FRAMES output frames at 5 fps
    min_span = int(np.ceil((clipops.MIN_FRAMES - 1) / resample.TARGET_FPS * FPS - 1e-9))
    takes: list[tuple[Body, int, int, int]] = []
    for b, actor in sorted(kept, key=lambda x: (x[1], x[0].span[0])):
        f0, f1 = b.span
        n = f1 - f0 + 1
        req = [K[POINT_JOINTS[p]] for p in retarget.REQUIRED]
        usable = np.zeros(n, dtype=bool)
        usable[b.frames - f0] = (b.state[:, req] > 0).all(axis=1)
        for a, z in clipops.present_runs(usable, np.arange(f0, f1 + 1) / FPS):
            if z - a - 1 < min_span:
                warnings.append(f"body {b.body_id}: frames {f0 + a}-{f0 + z - 1} too short for a clip, skipped")
                continue
            takes.append((b, actor, f0 + a, f0 + z))
    if not takes:
        raise AdapterError(
            path,
            f"no body has a stretch of tracked frames long enough for a clip ({min_span + 1} frames at {FPS:g} fps)",
        )
    group = path.stem if lab["mutual"] else None  # the people (and pieces) of one interaction
    for track, (b, actor, a, z) in enumerate(takes):
        yield _take(
            path,
            sha,
            b,
            actor,
            a,
            z,
            R,
            track,
            group,
            lab,
            warnings,
            {
                "up_estimate": how,
                "camera_pitch_deg": round(tilt, 3),
                "bodies_in_file": len(bodies),
                "source_frames": skel.n_frames,
                "dropped_bodies": [{"body_id": d.body.body_id, "rule": d.rule} for d in dropped],
            },
        )


def _take(
    path: Path,
    sha: str,
    b: Body,
    actor: int,
    a: int,
    z: int,
    R: np.ndarray,
    track: int,
    group: str | None,
    lab: dict,
    warnings: list[str],
    file_meta: dict,
) -> Take:
    n = z - a
    rows = (b.frames >= a) & (b.frames < z)
    xyz = np.full((n, N_JOINTS, 3), np.nan)
    state = b.state[rows]
    # Not-tracked joints are unknown (NaN); inferred ones are kept and counted below.
    xyz[b.frames[rows] - a] = np.where((state > 0)[..., None], b.xyz[rows], np.nan) @ R.T
    pts = body_points(xyz)
    times = np.arange(a, z) / FPS
    dropped_points = []
    for name in list(pts):
        if name in retarget.REQUIRED:
            continue
        # An optional point with a gap the shared filler cannot bridge is left to retargeting.
        if np.isnan(clipops.fill_gaps(pts[name], times)).any():
            dropped_points.append(name)
            del pts[name]
    inferred = state == 1
    meta = {
        **lab["meta"],
        **file_meta,
        "body_id": b.body_id,
        "actor": actor,
        "start_frame": a,
        "end_frame": z - 1,
        "frames_present": int(rows.sum()),
        "inferred_fraction": round(float(inferred.mean()), 4),
        "inferred_joints": int(inferred.sum()),
        "not_tracked_joints": int((state == 0).sum()),
        "inferred_fraction_by_point": {p: round(float(inferred[:, K[j]].mean()), 4) for p, j in POINT_JOINTS.items()},
        "dropped_points": dropped_points,
        "joints": dict(
            POINT_JOINTS, Spine="SpineBase-SpineMid-SpineShoulder", Chest="SpineBase-SpineMid-SpineShoulder"
        ),
    }
    prov = Provenance(
        source="ntu",
        dataset=lab["dataset"],
        source_path=str(path),
        source_sha256=sha,
        label=lab["label"],
        subject=lab["subject"],
        tags=["mutual"] if lab["mutual"] else [],
        meta=meta,
        track=track,
        group_id=group,
    )
    return Take(points=pts, times=times, source_fps=FPS, provenance=prov, warnings=list(warnings))


ADAPTER = register(Adapter(name="ntu", extensions=(".skeleton",), read=read_takes, companions=lambda path: []))
