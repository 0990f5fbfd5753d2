"""What the viewer's API answers, as plain JSON-able dicts: a clip's details and lineage, its
frames for the player, the retargeting review (source and canonical skeletons, the bone-direction
error per frame) and a run's generated clips beside their reference."""

from __future__ import annotations

import numpy as np

from animgan.formats import bvh as bvh_format
from animgan.formats import gltf as gltf_format
from animgan.ops import canonical_bvh, canonical_gltf, kinematics
from animgan.web import clips
from animgan.web.viewer import motion, review, sources
from animgan.web.viewer.dataset import Build
from animgan.web.viewer.table import COLUMNS, Catalogue

CANONICAL_STYLE = {"colour": "#2563eb"}
SOURCE_STYLE = {"colour": "#ea580c", "opacity": 0.7, "radius": 0.011}
# a clip's details: every column of the table but the hash, and the duration
DETAIL_FIELDS = (*(c for c in COLUMNS if c != "source_sha256"), "duration")


def finite(x: np.ndarray, digits: int = 3) -> list:
    """Numbers for JSON: NaN and inf as null (JSON has neither)."""
    return [round(float(v), digits) if np.isfinite(v) else None for v in np.asarray(x, dtype=np.float64)]


def title(row: dict) -> str:
    what = " / ".join(str(row[k]) for k in ("label", "style") if row.get(k)) or row["seq_id"][:8]
    return f"{what} · {row['kind'] if row['kind'] != 'real' else row['split']}"


def reviewable(row: dict) -> tuple[bool, str]:
    """Whether the review can be asked for (it may still find the source gone or changed)."""
    if row["kind"] != "real":
        return False, "a derived clip has no source take of its own: review the clip it was made from"
    if row["source"] in sources.NOT_REREAD:
        return False, f"the review does not re-read {sources.NOT_REREAD[row['source']]}"
    return True, ""


def details(cat: Catalogue, row: dict) -> dict:
    """The clip's fields, its parents and the clips made from it (each one click away)."""
    parents = list(row["derived_from"] or [])
    known = cat.brief(parents)
    can, why = reviewable(row)
    return {
        **{k: row.get(k) for k in DETAIL_FIELDS},
        "title": title(row),
        "parents": [known.get(p, {"seq_id": p, "missing": True}) for p in parents],
        "children": cat.children(row["seq_id"]),
        "reviewable": can,
        "review_note": why,
    }


def clip_payload(cat: Catalogue, row: dict) -> dict:
    """The player's JSON of one clip of the build."""
    where = cat.location(row["seq_id"])
    assert where is not None  # row came from the catalogue
    rot, root = motion.motion(*where)
    return clips.payload(rot, root, row["fps"], title(row), seq_id=row["seq_id"])


def clip_file(cat: Catalogue, row: dict, kind: str) -> bytes:
    """One clip as the bytes of a .glb or .bvh file (the exports' own writers)."""
    where = cat.location(row["seq_id"])
    assert where is not None  # row came from the catalogue
    rot, root = motion.motion(*where)
    if kind == "glb":
        return gltf_format.to_bytes(canonical_gltf.clip_to_gltf(rot, root, fps=row["fps"], name=row["seq_id"]))
    return bvh_format.format_bvh(canonical_bvh.clip_to_bvh(rot, root, fps=row["fps"])).encode()


def review_payload(build: Build, cat: Catalogue, cache: sources.TakeCache, row: dict) -> dict:
    """The source take as the adapter read it beside the canonical clip, in the clip's frame, and
    per clip frame the angle between each canonical bone and its source bone.  Raises
    sources.SourceUnavailable when the source is gone, changed or not re-readable."""
    can, why = reviewable(row)
    if not can:
        raise sources.SourceUnavailable("unsupported", why)
    where = cat.location(row["seq_id"])
    assert where is not None
    take = cache.get(build, row, motion.meta(*where))
    rot, root = motion.motion(*where)
    fps = float(row["fps"])
    joints = kinematics.forward_kinematics(rot, root, with_end_sites=True)
    at = float(row["start_time"]) + np.arange(len(rot)) / fps  # the clip's frames in the take's time
    scale = sources.leg_scale(take)
    points = {n: review.sample(take.times, v, at) for n, v in take.points.items()}
    errors, align = review.review(joints, root, points, scale)
    frames, shown_fps = sources.window(take, float(row["start_time"]), (len(rot) - 1) / fps)
    drawn = align.apply(take.drawn[frames])
    placement = sources.placement_roots(drawn, take.bones)
    keep, bones = sources.leave_out(take.bones, drawn.shape[1], placement)
    stands_for = [take.canonical[k] if take.canonical else None for k in keep]
    summary = errors.summary()
    canonical = clips.payload(
        rot, root, fps, f"canonical · {fps:g} fps", style=CANONICAL_STYLE, points=list(review.CANONICAL_POINTS)
    )
    source = clips.payload_from_positions(
        drawn[:, keep],
        bones,
        shown_fps,
        f"source · {take.rig} · {shown_fps:g} fps",
        style=SOURCE_STYLE,
        # its first frame's place on the clip's clock, and the nearest frame to each instant
        start=round(float(take.times[frames[0]]) - float(row["start_time"]), 6),
        nearest=True,
        # the point the player takes as the figure's root (trail, follow, in place): the hips
        root=stands_for.index("Hips") if "Hips" in stands_for else 0,
        points=stands_for,  # the canonical point each drawn point stands for (null: none)
    )
    notes = [
        f"source scaled by {scale:.3f} (canonical leg / the source's), turned {np.degrees(align.yaw):.1f} degrees "
        "about the vertical into the clip's heading",
        "ankle -> ball of the foot is not compared: the foot is solved relative to the source's flat-foot pitch",
    ]
    hips = keep[source["root"]]
    for k in placement:
        gap = np.linalg.norm(drawn[:, k] - drawn[:, hips], axis=-1)
        notes.append(
            f"the rig's root {take.names[k] if take.names else k!r} is not drawn: it is no bone but where the take "
            f"is placed ({gap.min():.1f} to {gap.max():.1f} m from the hips over the clip)"
        )
    if shown_fps < take.fps - 1e-6:
        notes.append(f"drawn at {shown_fps:g} of its {take.fps:g} fps (a long window); the error uses every clip frame")
    worst_names = [errors.bones[k] if k >= 0 else None for k in errors.worst_bone]
    return {
        "seq_id": row["seq_id"],
        "canonical": canonical,
        "source": source,
        "errors": {
            "fps": fps,
            "mean": finite(errors.mean),
            "worst": finite(errors.worst),
            "worst_bone": worst_names,
            "bones": [
                {k: (round(v, 3) if isinstance(v, float) else v) for k, v in b.items()} for b in summary["bones"]
            ],
            "all": {k: (None if v is None else round(v, 3)) for k, v in summary["all"].items()},
        },
        "source_info": {
            "adapter": take.adapter,
            "source_path": row["source_path"],
            "rig": take.rig,
            "fps": round(take.fps, 4),
            "frames": int(len(frames)),
            "mapping": take.mapping,
            "check": "the file's SHA-256 matches the clip's source_sha256",
        },
        "notes": notes,
    }


def generated_payload(
    row: dict, ref: dict, samples: list[tuple[np.ndarray, np.ndarray]], model: str, seed: int
) -> list[dict]:
    """The reference and each generated clip, for the player side by side."""
    out = [{**ref, "title": f"reference · {title(row)}"}]
    for i, (rot, root) in enumerate(samples):
        out.append(clips.payload(rot, root, row["fps"], f"{model} sample {i + 1} (seed {seed})"))
    return out
