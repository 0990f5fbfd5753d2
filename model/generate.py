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
from animgan.core.files import atomic_path, atomic_write_text, sha256_file
from animgan.core.motion import Clip, Provenance
from animgan.model import data as mdata
from animgan.model.checkpoint import LAST, CheckpointError, load_checkpoint, run_embedder
from animgan.model.config import TrainConfig, settled
from animgan.model.networks import Generator, sample_noise
from animgan.ops import kinematics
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
        g = Generator(
            cfg.model, len(ck["vocab"]), hidden=cfg.g_hidden, dropout=settled(cfg.dropout, "dropout"), skip=cfg.g_skip
        )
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


def sample_rotations(g: Generator, codes: np.ndarray, label_index: int, n: int, noise: str, seed: int) -> np.ndarray:
    """n clips of G's local rotations (n, T, 21, 4) for one condition: pose codes (T, 20) of a
    reference (zeros for the C-GAN) and a label's index; the noise is drawn from `seed`."""
    gen = torch.Generator().manual_seed(int(seed))
    with torch.no_grad():
        z = sample_noise(n, len(codes), gen, noise)
        c = torch.from_numpy(codes)[None].expand(n, -1, -1)
        return g(c, torch.full((n,), label_index, dtype=torch.long), z).numpy().astype(np.float64)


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
    rot = sample_rotations(g, codes, lab, n, settled(cfg.noise, "noise"), seed)

    op = OPERATORS[cfg.model]
    root = root_track(cfg.model, ref, n_frames)
    parents = [ref.seq_id] if ref is not None else []
    sha = sha256_file(ck_path)
    clips: list[Clip] = []
    cleanup: list[dict] = []
    for i in range(n):
        r, p = finish_clip(rot[i], root, foot_cleanup, cleanup, fps)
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
    out.mkdir(parents=True, exist_ok=True)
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


# ----------------------------------------------------------------------------------------- preview
# (joint, parent) pairs of the figure drawn in previews: bones and the end sites
BONES = [(j, p) for j, p in enumerate(sk.PARENTS) if p >= 0] + [
    (sk.N_JOINTS + k, j) for k, j in enumerate(sk.END_SITES)
]
PANEL_PX = (300, 340)  # each view's panel, width x height (pixels at PREVIEW_DPI)
PREVIEW_DPI = 100
VIEWS = ("front", "side")  # the preview's rows
MARGIN = 0.08  # of the figure's extent, each side
GRID_M = 0.5  # floor grid spacing
GRID_DEPTH_M = 1.5  # how far the grid reaches nearer and farther than the hips


def project(pos: np.ndarray, view: str, elevation_deg: float) -> np.ndarray:
    """World points (..., 3) -> (..., 2) in an orthographic view from slightly above: "front"
    looks at the rest pose's face (from +Z, the character's left on the right), "side" at its
    right side (from -X, walking forward goes right).  Farther floor lies higher in the picture."""
    e = np.radians(elevation_deg)
    x, y, z = pos[..., 0], pos[..., 1], pos[..., 2]
    if view == "front":
        return np.stack([x, y * np.cos(e) - z * np.sin(e)], axis=-1)
    return np.stack([z, y * np.cos(e) + x * np.sin(e)], axis=-1)


def floor_under_hips(pos: np.ndarray) -> np.ndarray:
    """(T, 3): the floor point (y = 0) under the hips of world positions (T, J, 3)."""
    return pos[:, 0] * [1.0, 0.0, 1.0]


def follow_windows(pos: list[np.ndarray], view: str, elevation_deg: float) -> tuple[list[np.ndarray], np.ndarray]:
    """Per clip, the view's lower-left corner per frame (T, 2) of a window that follows the floor
    point under the hips, and the window's size (2,) in metres: one size for every clip, the
    smallest that holds each figure in every frame with MARGIN and has the panel's shape."""
    anchors, lo, hi = [], np.full(2, np.inf), np.full(2, -np.inf)
    for p in pos:
        a = project(floor_under_hips(p), view, elevation_deg)  # (T, 2)
        rel = project(p, view, elevation_deg) - a[:, None]
        lo, hi = np.minimum(lo, rel.min((0, 1))), np.maximum(hi, rel.max((0, 1)))
        anchors.append(a)
    half_u = max(-lo[0], hi[0])
    lo, hi = np.array([-half_u, min(lo[1], 0.0)]), np.array([half_u, hi[1]])
    span = (hi - lo) * (1 + 2 * MARGIN)
    px = np.asarray(PANEL_PX, dtype=np.float64)
    size = px * float((span / px).max())
    corner = (lo + hi) / 2 - size / 2
    return [a + corner for a in anchors], size


def floor_grid(centre: np.ndarray, view: str, elevation_deg: float, across: float) -> np.ndarray:
    """Segments (n, 2, 2), in the view, of the floor grid (y = 0, lines every GRID_M, fixed in
    the world so it scrolls as the figure moves) around the floor point `centre` (3,): `across`
    metres to either side, GRID_DEPTH_M nearer and farther."""
    half = np.array([across, GRID_DEPTH_M] if view == "front" else [GRID_DEPTH_M, across])  # (x, z)
    lo, hi = centre[[0, 2]] - half, centre[[0, 2]] + half
    xs = np.arange(np.ceil(lo[0] / GRID_M), np.floor(hi[0] / GRID_M) + 1) * GRID_M
    zs = np.arange(np.ceil(lo[1] / GRID_M), np.floor(hi[1] / GRID_M) + 1) * GRID_M
    along_z = np.stack([np.stack([xs, 0 * xs, np.full_like(xs, v)], -1) for v in (lo[1], hi[1])], 1)
    along_x = np.stack([np.stack([np.full_like(zs, v), 0 * zs, zs], -1) for v in (lo[0], hi[0])], 1)
    return project(np.concatenate([along_z, along_x]), view, elevation_deg)


def write_preview(
    path: Path,
    ref: Clip | None,
    clips: list[Clip],
    max_panels: int = 5,
    elevation_deg: float = 12.0,
    fps: float = DEFAULT_FPS,
) -> Path:
    """A GIF at the clips' rate: stick figures of the reference and the generated clips in
    columns, a front view above a side view (rows VIEWS), each panel PANEL_PX on a floor grid.
    Each panel's window follows its figure (the floor under the hips) and is sized to the figures'
    extent, so a clip that walks away stays in frame and fills its panel."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure  # not pyplot: no global figure to close, any backend
    from PIL import Image

    items = ([("reference", ref)] if ref is not None else []) + [(f"generated {i}", c) for i, c in enumerate(clips)]
    items = items[:max_panels]
    pos = [kinematics.forward_kinematics(c.rotations, c.root_position, with_end_sites=True) for _, c in items]
    n_frames = max(len(p) for p in pos)
    inches = np.asarray(PANEL_PX) * (len(items), len(VIEWS)) / PREVIEW_DPI
    fig = Figure(figsize=tuple(inches), dpi=PREVIEW_DPI)
    canvas, axes = FigureCanvasAgg(fig), fig.subplots(len(VIEWS), len(items), squeeze=False)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1, wspace=0, hspace=0)  # panels of exactly PANEL_PX
    panels = []  # (view, axes, bones, grid, the figure in the view (T, 26, 2), floor under the hips, corners, size)
    for row, view in enumerate(VIEWS):
        corners, size = follow_windows(pos, view, elevation_deg)
        for col, ((title, _), p) in enumerate(zip(items, pos)):
            ax = axes[row, col]
            ax.set_xticks([]), ax.set_yticks([])
            ax.spines[:].set_color("0.75")
            grid = ax.add_collection(LineCollection([], colors="0.82", lw=0.7, antialiased=False))
            ax.text(0.03, 0.97, f"{title}, {view}", transform=ax.transAxes, fontsize=9, va="top")
            ink = "tab:blue" if title == "reference" else "tab:red"
            bones = ax.add_collection(LineCollection([], colors=ink, lw=2.5, capstyle="round"))
            fig2d = project(p, view, elevation_deg)
            panels.append((view, ax, bones, grid, fig2d, floor_under_hips(p), corners[col], size))
    clock = axes[0, 0].text(0.97, 0.97, "", transform=axes[0, 0].transAxes, fontsize=8, va="top", ha="right")
    palette, frames = preview_palette(), []
    for t in range(n_frames):  # the limits move: every frame is drawn whole
        for view, ax, bones, grid, p, floor, corner, size in panels:
            k = min(t, len(p) - 1)  # a shorter clip holds its last frame
            bones.set_segments(p[k][np.asarray(BONES)])
            grid.set_segments(floor_grid(floor[k], view, elevation_deg, float(size[0])))
            ax.set_xlim(corner[k, 0], corner[k, 0] + size[0]), ax.set_ylim(corner[k, 1], corner[k, 1] + size[1])
        clock.set_text(f"frame {t + 1}/{n_frames}")  # no two frames alike: the GIF keeps every one
        canvas.draw()
        rgb = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3])
        frames.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
    with atomic_path(path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=1000.0 / fps, loop=0)
    return path


def preview_palette():
    """The preview's inks (text, tab:blue, tab:red) blended into white (antialiased edges) and its
    greys (borders, floor): a fixed palette keeps strokes crisp and the GIF smaller than an
    adaptive one per frame."""
    from PIL import Image

    inks = np.array([[0, 0, 0], [31, 119, 180], [214, 39, 40]], dtype=np.float64)
    a = np.linspace(0.0, 1.0, 10)[:, None, None]
    pal = np.concatenate([(inks * (1 - a) + 255 * a).reshape(-1, 3), [[191] * 3, [209] * 3]]).round().astype(np.uint8)
    img = Image.new("P", (1, 1))
    img.putpalette(pal.ravel().tolist())
    return img
