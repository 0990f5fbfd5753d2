"""A quick look at what the video adapter saw: detected keypoints drawn on a few frames, and the
retargeted canonical skeleton at the same instants beside them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from animgan.adapters import video
from animgan.core import skeleton as sk
from animgan.ops import clips as clipops
from animgan.ops import kinematics

# BlazePose-33 limbs to draw (pairs of landmark indices).
LIMBS = (
    (11, 12),
    (11, 13),
    (13, 15),
    (12, 14),
    (14, 16),
    (11, 23),
    (12, 24),
    (23, 24),
    (23, 25),
    (25, 27),
    (27, 31),
    (24, 26),
    (26, 28),
    (28, 32),
    (7, 8),
    (0, 7),
    (0, 8),
)
COLOURS = ((255, 64, 64), (64, 200, 64), (64, 128, 255), (255, 200, 0), (200, 64, 255))  # RGB per track


def _draw(rgb: np.ndarray, xy: np.ndarray, colour) -> None:
    import cv2

    r = max(2, round(max(rgb.shape[:2]) / 250))
    for a, b in LIMBS:
        cv2.line(rgb, tuple(int(v) for v in xy[a]), tuple(int(v) for v in xy[b]), colour, r, cv2.LINE_AA)
    for p in xy[:33]:
        cv2.circle(rgb, (int(p[0]), int(p[1])), r + 1, (255, 255, 255), -1, cv2.LINE_AA)


def _frame(path: Path, index: int) -> np.ndarray | None:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, bgr = cap.read()
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if ok else None
    finally:
        cap.release()


def preview(video_path: str | Path, out_png: str | Path, frames: int = 4, **options) -> Path:
    """Write a PNG: `frames` evenly spaced moments, each the video frame with every tracked
    person's keypoints and, below it, the canonical skeletons (front view, metres).  `options`
    go to `video.read_takes` (e.g. models_dir, max_seconds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(video_path)
    stats: dict = {}
    takes = list(video.read_takes(path, stats=stats, **options))
    times, tracks = np.asarray(stats["times"]), stats["tracks"]
    fps = takes[0].provenance.meta["video_fps"] if takes else None
    seen = sorted({k for tr in tracks for k, r in enumerate(tr.results, tr.start) if r is not None})
    if not seen:
        raise ValueError(f"{path}: nobody was tracked")
    picks = [seen[i] for i in np.linspace(0, len(seen) - 1, min(frames, len(seen))).round().astype(int)]
    clips = [(tk, clipops.take_to_clips(tk)) for tk in takes]
    fig, axes = plt.subplots(
        2, len(picks), figsize=(4 * len(picks), 8), squeeze=False, gridspec_kw={"height_ratios": [1.2, 1]}
    )
    for col, k in enumerate(picks):
        t = times[k]
        rgb = _frame(path, int(round(t * (fps or 1.0))))
        if rgb is not None:
            for tr in tracks:
                i = k - tr.start
                if 0 <= i < len(tr.results) and tr.results[i] is not None:
                    _draw(rgb, tr.results[i].xy, COLOURS[tr.id % len(COLOURS)])
            axes[0, col].imshow(rgb)
        axes[0, col].set_title(f"t = {t:.2f} s")
        axes[0, col].axis("off")
        ax = axes[1, col]
        for tk, cs in clips:
            j = _pose_at(tk, cs, t)
            if j is None:
                continue
            c = np.array(COLOURS[tk.provenance.meta["person"] % len(COLOURS)]) / 255
            for child, parent in enumerate(sk.PARENTS):
                if parent >= 0:
                    ax.plot(j[[parent, child], 0], j[[parent, child], 1], "-", color=c, lw=2)
            ax.plot(j[sk.INDEX["LeftHand"], 0], j[sk.INDEX["LeftHand"], 1], "o", color=c, ms=5)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m), front view")
        ax.set_ylim(-0.1, 2.0)
    fig.suptitle(f"{path.name}: {len(takes)} take(s); keypoints above, canonical skeleton below (dot = left hand)")
    fig.tight_layout()
    out = Path(out_png)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _pose_at(take, clips, t: float) -> np.ndarray | None:
    """Canonical joint positions (21, 3) of the take's clip frame nearest to video time t."""
    rel = t - take.times[0]
    for c in clips:
        i = int(round((rel - c.start_time) * c.fps))
        if -1 <= i <= c.n_frames:  # one 5 fps frame either side: the take's ends
            i = min(max(i, 0), c.n_frames - 1)
            return kinematics.forward_kinematics(c.rotations[i : i + 1], c.root_position[i : i + 1])[0]
    return None
