"""Generation with a trained run: n clips for a reference (STC-GAN) or a label (C-GAN), exported
as BVH (canonical skeleton, Frame Time 0.2) with a stick-figure preview GIF (front and side views).

Reference: a seq_id of the data set the run was trained on, or a BVH file (read through the BVH
adapter and cut like every input: `ops.clips.take_to_clips`, first clip).  The whole reference is
generated at once (the generator is recurrent, so any length up to 300 frames works).

Root motion: the generator outputs joint rotations only.  STC-GAN copies the reference's root
trajectory (positions), which keeps the reference's speed and path - the property the paper asks
of STC-GAN; the generated root rotation still sets the heading.  The C-GAN has no trajectory to
follow, so its root stays over the origin at the reference's mean hip height (or the rest hip
height without a reference).  Every generated clip is then normalised like any clip
(`ops.clips.normalise`: origin, feet on the ground, facing +Z at frame 0, sign-continuous
quaternions), its feet are planted where they touch the ground (`ops.contacts.clean_foot_skating`:
leg IK holds a slow foot on the floor still; `foot_cleanup=False` / `--no-foot-cleanup` skips
it) and checked against the shard contract (`schemas.shards.validate_table` and
`check_positions`) before it is written: kind "augmented", derived_from [reference seq_id], operator
"stc-gan" / "c-gan" (kind "real" with no derived_from for a C-GAN clip made without a reference).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow.compute as pc
import torch

from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_text, sha256_file
from animgan.core.motion import Clip, Provenance
from animgan.model import data as mdata
from animgan.model.checkpoint import LAST, CheckpointError, load_checkpoint, run_embedder
from animgan.model.config import TrainConfig, settled
from animgan.model.networks import Generator, sample_noise, split_output
from animgan.model.preview import write_preview
from animgan.model.steps import make_generator
from animgan.ops.clips import normalise
from animgan.ops.contacts import clean_foot_skating
from animgan.pipeline.rows import clips_to_table, derived_id, table_to_clips
from animgan.schemas.shards import check_positions, validate_table

OPERATORS = {"stc": "stc-gan", "cgan": "c-gan"}
DEFAULT_FPS = 5.0  # a checkpoint saved before runs recorded their data set's rate


class GenerationError(ValueError):
    pass


def load_generator(run_dir: str | Path, checkpoint: str | Path | None = None) -> tuple[Generator, dict, Path]:
    path = Path(checkpoint) if checkpoint else Path(run_dir) / LAST
    if not path.is_file():
        raise GenerationError(f"{path}: no checkpoint (train the run first)")
    try:
        ck = load_checkpoint(path)
        cfg = TrainConfig.from_dict(ck["config"])
        g = make_generator(cfg, len(ck["vocab"]))
        g.load_state_dict(ck["G"])
    except CheckpointError as e:
        raise GenerationError(str(e)) from None
    except (KeyError, TypeError, ValueError, RuntimeError) as e:  # the format's tag, not its content
        raise GenerationError(f"{path}: a damaged checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    g.eval()
    return g, ck, path


def reference_clip(reference: str | Path, shards: str | Path | None) -> Clip:
    """A BVH file's first clip, or the clip with this seq_id in the run's data set."""
    p = Path(reference)
    if p.suffix.lower() == ".bvh":
        if not p.is_file():
            raise GenerationError(f"{p}: no such BVH file")
        from animgan.adapters import bvh
        from animgan.ops.clips import take_to_clips

        for take in bvh.read_takes(p):
            clips = take_to_clips(take)
            if clips:
                return clips[0]
        raise GenerationError(f"{p}: no clip in the file")
    if shards is None or not Path(shards).is_dir():
        raise GenerationError(f"{reference!r} is not a BVH file and the run's data set ({shards}) is not here")
    table = mdata.read_all(Path(shards), columns=None)
    hit = table.filter(pc.equal(table.column("seq_id"), str(reference)))
    if hit.num_rows == 0:
        raise GenerationError(f"no clip with seq_id {reference!r} in {shards}")
    return table_to_clips(hit)[0]


def root_track(model: str, ref: Clip | None, n_frames: int) -> np.ndarray:
    if model == "stc" and ref is not None:
        return ref.root_position.astype(np.float64)
    height = float(ref.root_position[:, 1].mean()) if ref is not None else float(sk.OFFSETS[0, 1])
    return np.tile([0.0, height, 0.0], (n_frames, 1))


def run_fps(ck: dict) -> float:
    """The frame rate of the data a checkpoint was trained on: what its clips play at."""
    return float(ck.get("fps", DEFAULT_FPS))


def finish_clip(
    rotations: np.ndarray,
    root: np.ndarray,
    foot_cleanup: bool = True,
    report: list | None = None,
    fps: float = DEFAULT_FPS,
) -> tuple[np.ndarray, np.ndarray]:
    """A generator output made a clip: normalised, then (by default) its feet planted.  What the
    cleanup did is appended to `report`."""
    r, p = normalise(rotations, root)
    if foot_cleanup:
        r, done = clean_foot_skating(r, p, fps)
        if report is not None:
            report.append(done)
    return r, p


def sample_rotations(
    g: Generator,
    codes: np.ndarray,
    label_index: int,
    n: int,
    noise: str,
    seed: int,
    reference: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """n clips of G's local rotations (n, T, 21, 4) and its moves of the root track (n, T, 3)
    (zeros for a generator that keeps it) for one condition: pose codes (T, 20) of a reference
    (zeros for the C-GAN), a label's index, and the reference's rotations (T, 21, 4) for a
    generator that reads them; the noise is drawn from `seed`."""
    gen = torch.Generator().manual_seed(int(seed))
    with torch.no_grad():
        z = sample_noise(n, len(codes), gen, noise)
        c = torch.from_numpy(codes)[None].expand(n, -1, -1)
        ref = (
            torch.from_numpy(np.array(reference, np.float32))[None].expand(n, -1, -1, -1)
            if reference is not None
            else None
        )
        rot, offset = split_output(g(c, torch.full((n,), label_index, dtype=torch.long), z, ref))
        moved = np.zeros((n, len(codes), 3)) if offset is None else offset.numpy().astype(np.float64)
        return rot.numpy().astype(np.float64), moved


def generate(
    run_dir: str | Path,
    reference: str | Path | None,
    n: int,
    out_dir: str | Path,
    label: str | None = None,
    seed: int = 0,
    preview: bool = True,
    frames: int | None = None,
    checkpoint: str | Path | None = None,
    rig: str | Path | None = None,
    foot_cleanup: bool = True,
) -> dict:
    """Generate `n` clips, write them as BVH (+ preview.gif) to `out_dir`; returns a summary
    (files, clip ids, validation result).  With `rig` (a humanoid BVH: Mixamo, CMU, ...), the
    files use that rig's hierarchy, rest pose and channel orders (ops/rig_export.py)."""
    from animgan.adapters import bvh
    from animgan.formats import bvh as bvh_format
    from animgan.ops import bvh_kinematics, canonical_bvh

    run, out = Path(run_dir), Path(out_dir)
    g, ck, ck_path = load_generator(run, checkpoint)
    cfg = TrainConfig.from_dict(ck["config"])
    fps = run_fps(ck)
    shards = ck["config"].get("shards")
    ref = reference_clip(reference, shards) if reference is not None else None
    if cfg.model == "stc" and ref is None:
        raise GenerationError("STC-GAN generates from a reference clip: pass a seq_id or a BVH file")
    vocab = list(ck["vocab"])
    field = cfg.label_field  # the column the C-GAN was conditioned on
    if cfg.model == "cgan":
        label = label if label is not None else (getattr(ref.provenance, field) if ref is not None else None)
        if label not in vocab:
            raise GenerationError(f"label {label!r} is not one the C-GAN was trained on: {', '.join(vocab)}")
    n_frames = ref.n_frames if ref is not None else int(frames or cfg.frames)
    embedder = run_embedder(run, cfg)  # None for the C-GAN
    if embedder is not None:
        stc_ref = cast(Clip, ref)  # STC-GAN always has a reference clip (checked above)
        codes = embedder(stc_ref.rotations).astype(np.float32)
    else:
        codes = np.zeros((n_frames, 20), np.float32)
    lab = vocab.index(label) if label in vocab else 0
    rot, moved = sample_rotations(
        g, codes, lab, n, settled(cfg.noise, "noise"), seed, ref.rotations if ref is not None else None
    )

    op = OPERATORS[cfg.model]
    root = root_track(cfg.model, ref, n_frames)
    parents = [ref.seq_id] if ref is not None else []
    sha = sha256_file(ck_path)
    clips: list[Clip] = []
    cleanup: list[dict] = []
    for i in range(n):
        r, p = finish_clip(rot[i], root + moved[i], foot_cleanup, cleanup, fps)
        labels: dict[str, Any] = {
            "label": ref.provenance.label if ref else None,
            "style": ref.provenance.style if ref else None,
        }
        if cfg.model == "cgan":
            labels[field] = label
        prov = Provenance(
            source="animgan-generate",
            dataset=ref.provenance.dataset if ref else "generated",
            source_path=str(ck_path),
            source_sha256=sha,
            **labels,
            meta={
                "model": cfg.model,
                "run": str(run),
                "seed": seed,
                "sample": i,
                "reference": str(reference) if reference is not None else None,
            },
        )
        clips.append(
            Clip(
                seq_id=derived_id(parents or [f"label:{label}"], op, f"{sha[:12]}:{seed}:{i}"),
                rotations=r.astype(np.float32),
                root_position=p.astype(np.float32),
                start_time=0.0,
                clip_index=i,
                n_clips_in_take=n,
                source_fps=fps,
                provenance=prov,
                fps=fps,
                kind="augmented" if parents else "real",
                derived_from=parents,
                operator=op,
                split=ref.split if ref is not None else "test",
            )
        )
    table = clips_to_table(clips)
    problems = validate_table(table, fps) + check_positions(table)
    if problems:
        raise GenerationError("generated clips break the shard contract: " + "; ".join(map(str, problems[:5])))
    from animgan.pipeline.outdir import claim_results

    claim_results(out, "generate")  # never over a folder of someone else's files
    stem = f"{cfg.model}_{(ref.seq_id[:8] if ref else label or 'clip')}".replace("/", "_").replace(" ", "_")
    files = []
    template = up = None
    if rig is not None:
        from animgan.ops import rig_export, rigmap

        try:
            template = bvh.read(rig)
            rmap = rigmap.map_rig(rigmap.Rig.of(template))
        except (bvh.AdapterError, rigmap.RigError) as e:
            raise GenerationError(f"--rig {rig}: {e}") from None
        up = bvh.detect_up(bvh_kinematics.world(template)[0], rmap)
    for i, clip in enumerate(clips):
        f = out / f"{stem}_{i:02d}.bvh"
        if template is not None and up is not None:  # both set together, from --rig
            bvh_format.write(f, rig_export.to_bvh(clip.rotations, clip.root_position, template, up, fps=fps))
        else:
            bvh_format.write(f, canonical_bvh.clip_to_bvh(clip.rotations, clip.root_position, fps=fps))
        files.append(str(f))
    gif = None
    if preview:
        gif = str(write_preview(out / f"{stem}_preview.gif", ref, clips, fps=fps))
    summary = {
        "model": cfg.model,
        "checkpoint": str(ck_path),
        "reference": None if ref is None else ref.seq_id,
        "label": label if cfg.model == "cgan" else getattr(cast(Clip, ref).provenance, field),  # STC: a reference
        "label_field": field,
        "seed": seed,
        "frames": n_frames,
        "fps": fps,
        "files": files,
        "preview": gif,
        "seq_ids": [c.seq_id for c in clips],
        "valid": True,
        "foot_cleanup": cleanup if foot_cleanup else None,
    }
    atomic_write_text(out / f"{stem}_generation.json", json.dumps(summary, indent=2))
    return summary
