"""The preview GIF of generated clips (`animgan generate`): stick figures of the reference and
the generated clips side by side, each seen from the front (top row) and the side (bottom row),
each view's window following the floor point under the hips over a floor grid, at the clips' rate."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from animgan.core.files import atomic_path
from animgan.core.motion import Clip
from animgan.ops import kinematics
from animgan.schemas.shards import DEFAULT_FPS

BONES = kinematics.FIGURE_BONES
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
