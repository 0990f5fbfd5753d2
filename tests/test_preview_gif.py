"""The preview GIF of `animgan generate` (model.preview.write_preview): one frame per clip frame at
the clip's rate, a front and a side view per clip, and every figure framed - measured from the
GIF's pixels: the drawn figure fills a good part of its panel and stays inside it in every frame,
also for a clip that walks many metres (a fixed window over the whole path fails this).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_blender import first_clip, sample_file

from animgan.core.motion import Clip

ROWS = 2  # write_preview's views: front above side
MIN_PANEL_PX = 300
MIN_FILL = 0.5  # the figure's drawn height / the panel's height, every frame
EDGE_PX = 2  # nearest a figure pixel may come to its panel's edge (a clipped figure touches it)


def figure_pixels(rgb: np.ndarray) -> np.ndarray:
    """The figures' coloured strokes (blue reference, red generated): saturated pixels; the floor,
    text and panel borders are grey."""
    rgb = rgb.astype(np.int16)
    return (rgb.max(-1) - rgb.min(-1)) > 60


def panel_boxes(path: Path, rows: int, cols: int) -> tuple[np.ndarray, tuple[int, int], list[int]]:
    """Per frame and panel, the figure's pixel box (top, bottom, left, right; NaN where none) in
    panel coordinates, the panel size (h, w), and each frame's duration (ms)."""
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        W, H = im.size
        h, w = H // rows, W // cols
        boxes, durations = [], []
        for frame in ImageSequence.Iterator(im):
            mask = figure_pixels(np.asarray(frame.convert("RGB")))
            durations.append(int(frame.info.get("duration", 0)))
            per = np.full((rows, cols, 4), np.nan)
            for r in range(rows):
                for c in range(cols):
                    ys, xs = np.nonzero(mask[r * h : (r + 1) * h, c * w : (c + 1) * w])
                    if len(ys) > 20:
                        per[r, c] = ys.min(), ys.max(), xs.min(), xs.max()
            boxes.append(per)
    return np.array(boxes), (h, w), durations


def framing_problems(boxes: np.ndarray, size: tuple[int, int]) -> list[str]:
    """Why figures are not framed (empty: every figure fills and stays inside its panel)."""
    h, w = size
    out = []
    if np.isnan(boxes).any():
        out.append(f"no figure drawn in {int(np.isnan(boxes[..., 0]).sum())} panel frames")
    top, bottom, left, right = np.moveaxis(boxes, -1, 0)
    fill = (bottom - top + 1) / h
    if np.nanmin(fill) < MIN_FILL:
        out.append(f"the figure fills as little as {np.nanmin(fill):.0%} of its panel's height (want {MIN_FILL:.0%})")
    edge = np.nanmin(np.stack([top, h - 1 - bottom, left, w - 1 - right]))
    if edge < EDGE_PX:
        out.append(f"a figure reaches its panel's edge ({edge:.0f} px from it)")
    off = np.nanmax(np.abs((left + right) / 2 - w / 2)) / w
    if off > 0.25:
        out.append(f"a figure drifts {off:.0%} of the panel's width off its centre")
    return out


def _cut(clip: Clip, n: int, seq_id: str) -> Clip:
    return replace(clip, seq_id=seq_id, rotations=clip.rotations[:n], root_position=clip.root_position[:n])


@pytest.fixture(scope="module")
def clips(sample_corpus):
    """A walk that goes many metres (the reference), a run and a wave (generated), one length."""
    walk, run, wave = (first_clip(sample_file(sample_corpus, f"{m}_*.bvh")) for m in ("walk", "run", "wave"))
    n = min(c.n_frames for c in (walk, run, wave))
    return _cut(walk, n, "walk"), [_cut(run, n, "run"), _cut(wave, n, "wave")]


def test_preview_frames_every_figure(clips, tmp_path):
    from PIL import Image

    from animgan.model.preview import write_preview

    ref, generated = clips
    travel = np.linalg.norm(np.ptp(ref.root_position[:, [0, 2]], axis=0))
    assert travel > 3.0, f"the walk goes {travel:.1f} m only"
    path = write_preview(tmp_path / "preview.gif", ref, generated, fps=5.0)
    assert path == tmp_path / "preview.gif" and not [p for p in tmp_path.iterdir() if p != path]
    cols = 1 + len(generated)
    boxes, size, durations = panel_boxes(path, ROWS, cols)
    assert framing_problems(boxes, size) == []
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == ref.n_frames
        assert im.size[1] // ROWS >= MIN_PANEL_PX and im.size[0] % cols == 0
    assert set(durations) == {200}  # 5 fps
    # the walk's window followed it: in the side view (walking goes right) the figure stays put
    side_centre = (boxes[:, 1, 0, 2] + boxes[:, 1, 0, 3]) / 2
    assert np.ptp(side_centre) < 0.3 * size[1]


def test_preview_of_a_clip_without_reference_and_a_short_one(clips, tmp_path):
    from PIL import Image

    from animgan.model.preview import write_preview

    ref, (run, wave) = clips
    path = write_preview(tmp_path / "p.gif", None, [run, _cut(wave, 5, "short")], fps=10.0)
    with Image.open(path) as im:
        assert im.n_frames == run.n_frames  # the longest clip; a shorter one holds its last frame
    boxes, size, durations = panel_boxes(path, ROWS, 2)
    assert set(durations) == {100}
    assert framing_problems(boxes, size) == []
