"""Video adapter: people on camera -> BlazePose 3-D landmarks -> one take per tracked person.

Gating: a landmark whose presence probability (inside the frame) is under 0.5 is NaN for that
frame.  Visibility (present *and* unoccluded) does not gate by default: BlazePose infers a
self-occluded limb from the rest of the body, and in side views one arm is behind the torso
for most of the take (the multi-person demo: one person's wrist at visibility 0.02-0.2
throughout), so gating on it at 0.5 discards most real footage.  `visibility_threshold=0.5`
turns that gate on; meta["occluded_fraction"] tells how much of a take was occluded.

Frames are decoded with OpenCV and sampled by time (`video_frames`; default 10 fps: the clips
are 5 fps, and tracking holds better at a few more); frames in between are only grabbed (cap.grab:
the codec still decodes them, inter-frame compression needs that, but the conversion to BGR and
the copy are skipped) and never retrieved.  The
pose pipeline (`video_pose`) gives per person per frame 33 body landmarks in metres
("world landmarks", hip-centred, camera-aligned) with visibility and presence.  Those become the
named body points of `ops.retarget`; points the model calls invisible are NaN for that frame and
the shared stage bridges short gaps.  Camera axes (x right, y down, z away) become Y-up
right-handed by a half turn about x: (x, -y, -z).  A person facing the camera then faces +Z with
their left at +X, which is the canonical T-pose's frame.

Root motion: world landmarks have no global translation.  The hip centre's image position and
the person's image scale (a weak-perspective fit of the world landmarks onto their image
positions) give a rough trajectory: sideways in metres from the image, depth from the scale under
an assumed field of view.  Height (`root_motion="ground"`, the default) comes from the feet:
the lowest foot landmark stays on the floor, so the hips drop when the knees bend; the image's
vertical estimate (`"image"`) carries the monocular foot-height noise into every frame (tai chi,
first 8 s, canonical clip: the lowest foot joint sits 0.13 m above the clip's floor in the median
frame, against 0.075 m grounded).  Jumps come out flat; a moving camera shows up as root motion.
`root_motion="none"` keeps the hips still.

Smoothing: Savitzky-Golay (scipy.signal.savgol_filter, ~0.5 s window, order 2) on each point's
track: a least-squares polynomial fit centred on each frame, so it removes landmark jitter
without the lag of a causal filter (One Euro) - the adapter has the whole video, so nothing
needs to be causal.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Iterator, cast

import numpy as np

from animgan.adapters import video_models as vm
from animgan.adapters import video_pose as vp
from animgan.adapters.base import Adapter, AdapterError, label_provenance, read_label_sidecar, register
from animgan.adapters.video_frames import open_video, sample_frames
from animgan.core.files import sha256_file
from animgan.core.motion import Provenance, Take
from animgan.ops import clips as clipops
from animgan.ops import retarget
from animgan.ops.tracks import smooth

EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v")
DEFAULT_SAMPLE_FPS = 10.0
DEFAULT_FOV_DEG = 60.0  # assumed field of view across the frame's longer side
MIN_TRACK_S = 0.5  # shorter tracks are detector noise or people passing the edge
ROOT_MOTION = {
    "ground": (
        "rough: sideways and depth from the image (hip centre, body scale, assumed {fov:g} deg field of "
        "view), height from the lowest foot kept on the floor (jumps come out flat); camera motion "
        "shows as root motion"
    ),
    "image": (
        "rough: all three axes from the image (hip centre, body scale, assumed {fov:g} deg field of view); "
        "camera motion shows as root motion"
    ),
    "none": "none: the hips stay at the origin",
}
CAMERA_TO_Y_UP = np.diag([1.0, -1.0, -1.0])  # x right, y down, z away -> x right, y up, z toward camera

# BlazePose-33 indices of each body point: one index, or several averaged.
POINT_LANDMARKS: dict[str, tuple[int, ...]] = {
    "Hips": (23, 24),
    "Neck": (11, 12),
    "Head": (7, 8),
    "HeadFront": (0,),
    "LeftArm": (11,),
    "LeftForeArm": (13,),
    "LeftHand": (15,),
    "LeftHandEnd": (17, 19),
    "RightArm": (12,),
    "RightForeArm": (14,),
    "RightHand": (16,),
    "RightHandEnd": (18, 20),
    "LeftUpLeg": (23,),
    "LeftLeg": (25,),
    "LeftFoot": (27,),
    "LeftToeBase": (31,),
    "RightUpLeg": (24,),
    "RightLeg": (26,),
    "RightFoot": (28,),
    "RightToeBase": (32,),
}
# HeadTop is left out: no landmark is on the crown, and the ears-to-eyes plane tilts too much
# between people to extrapolate one; the retargeter then aims the head along neck -> mid-ears.


# ------------------------------------------------------------------------------ landmarks -> points
def usable_mask(
    visibility: np.ndarray, presence: np.ndarray, presence_threshold: float, visibility_threshold: float | None
) -> np.ndarray:
    """Which landmarks (T, 39) to keep: present in the frame and, if asked, also unoccluded."""
    ok = presence >= presence_threshold
    if visibility_threshold is not None:
        ok &= visibility >= visibility_threshold
    return ok


def gate(world: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """World landmarks (T, 39, 3) with the unusable ones set to NaN."""
    out = world.copy()
    out[~usable] = np.nan
    return out


def weak_perspective_root(
    xy: np.ndarray, world: np.ndarray, usable: np.ndarray, width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG
) -> np.ndarray:
    """Rough camera-frame hip positions (T, 3; x right, y down, z away, metres).

    Per frame the image scale s (pixels per metre) is the least-squares fit of the hip-centred
    world landmarks' (x, y) onto their hip-centred image positions; the hip centre then sits at
    ((u - cx) / s, (v - cy) / s, f / s) with f from the assumed field of view."""
    hips_px = xy[:, (23, 24)].mean(axis=1)  # (T, 2)
    img = xy[:, :33] - hips_px[:, None]
    wxy = world[:, :33, :2] - world[:, (23, 24), :2].mean(axis=1)[:, None]
    m = usable[:, :33].astype(float)
    s = np.sum(m * np.sum(img * wxy, axis=2), axis=1) / np.maximum(np.sum(m * np.sum(wxy**2, axis=2), axis=1), 1e-9)
    s = np.where(s > 1e-6, s, np.nan)
    f = max(width, height) / (2.0 * math.tan(math.radians(fov_deg) / 2))
    return np.stack([(hips_px[:, 0] - width / 2) / s, (hips_px[:, 1] - height / 2) / s, f / s], axis=1)


FOOT_LANDMARKS = (27, 28, 29, 30, 31, 32)  # ankles, heels, foot indices


def ground_height(world: np.ndarray) -> np.ndarray:
    """Per frame, the camera-frame y (down) of the lowest foot landmark below the hips (T,):
    keeping it on the floor makes the hips' height follow the legs.  NaN where no foot is seen."""
    feet = world[:, FOOT_LANDMARKS, 1]
    out = np.full(len(world), np.nan)
    seen = np.isfinite(feet).any(axis=1)
    out[seen] = np.nanmax(feet[seen], axis=1)
    return out


def body_points(world: np.ndarray, root: np.ndarray | None) -> dict[str, np.ndarray]:
    """Gated world landmarks (T, 39, 3, camera axes) + root (T, 3) -> named body points, Y up."""
    pts = {}
    for name, idx in POINT_LANDMARKS.items():
        p = world[:, list(idx)].mean(axis=1)  # NaN if any part is NaN
        if root is not None:
            p = p + root
        pts[name] = p @ CAMERA_TO_Y_UP.T
    return pts


def _labels(path: Path) -> dict:
    """`<video stem>.labels.json` beside the video: {"label", "style", "subject", "text"}."""
    return read_label_sidecar(path.with_name(path.stem + ".labels.json"))


# ------------------------------------------------------------------------------ the adapter
def complete_runs(
    points: dict[str, np.ndarray], times: np.ndarray
) -> Iterator[tuple[int, int, dict[str, np.ndarray], list[str]]]:
    """Cut a track where a required point stays unseen longer than the shared stage bridges
    (ops.clips.MAX_GAP_S), and drop from each piece the optional points that would keep a gap
    after bridging (missing at an end, or for too long): the retargeter falls back for those.
    Yields (start, stop, points, dropped names)."""
    # (T,) bools, one per frame: every required point is seen (.all(axis=1) of a 2-D array)
    required = cast(np.ndarray, np.stack([np.isfinite(points[n][:, 0]) for n in retarget.REQUIRED], axis=1).all(axis=1))
    for c, d in clipops.present_runs(required, times, clipops.MAX_GAP_S):
        piece, dropped = {}, []
        for name, p in points.items():
            if name in retarget.REQUIRED or np.isfinite(clipops.fill_gaps(p[c:d], times[c:d])).all():
                piece[name] = p[c:d]
            else:
                dropped.append(name)
        yield c, d, piece, dropped


def read_takes(
    path: str | Path,
    *,
    models_dir: str | os.PathLike | None = None,
    landmark_model: str = "lite",
    sample_fps: float = DEFAULT_SAMPLE_FPS,
    max_seconds: float | None = None,
    max_people: int = 4,
    detect_every: int = 5,
    presence_threshold: float = 0.5,
    visibility_threshold: float | None = None,
    max_gap_s: float = 1.0,
    min_track_s: float = MIN_TRACK_S,
    smooth_s: float = 0.5,
    root_motion: str = "ground",
    fov_deg: float = DEFAULT_FOV_DEG,
    threads: int = 2,
    stats: dict | None = None,
    **_: object,
) -> Iterator[Take]:
    """The adapter entry point: one video -> one take per tracked person (and per stretch of
    that person separated by more than `max_gap_s` unseen, or with a required point unseen for
    longer than the shared stage bridges)."""
    path = Path(path)
    if root_motion not in ROOT_MOTION:
        raise ValueError(f"root_motion must be one of {', '.join(ROOT_MOTION)}, not {root_motion!r}")
    # the video first, so a file that does not decode is refused as such even without models
    cap, fps, width, height, n_frames = open_video(path)
    try:
        models = vp.PoseModels(
            models_dir or os.environ.get(vm.ENV_VAR) or None, landmark_model=landmark_model, threads=threads
        )
    except AdapterError as e:  # missing or wrong model: report it against the video being read
        cap.release()
        raise AdapterError(path, f"{e.path}: {e.reason}") from None
    info: dict = {}
    try:
        times, tracks = vp.track_people(
            sample_frames(cap, fps, sample_fps, max_seconds, info),
            models,
            max_people=max_people,
            detect_every=detect_every,
            max_gap_s=max_gap_s,
        )
    finally:
        cap.release()
    if not info.get("sampled"):
        raise AdapterError(path, "no frame could be decoded")
    if stats is not None:
        # an opt-in out-parameter: counts for benchmarks, the raw tracks for the preview
        stats.update(
            calls=dict(models.calls),
            sampled=info["sampled"],
            frames_read=info["grabbed"],
            times=list(times),
            tracks=tracks,
        )
    times_a = np.asarray(times)
    eff_fps = fps / max(1.0, fps / sample_fps)
    window = max(3, int(round(smooth_s * eff_fps)) | 1)
    sha = sha256_file(path)
    labels = _labels(path)
    common = {
        "video_fps": fps,
        "width": width,
        "height": height,
        "frame_count": n_frames,
        "frames_read": info["grabbed"],
        "sampled_frame_range": info["frame_range"],
        "sample_fps": eff_fps,
        "model": f"BlazePose detector + landmark-{models.landmark_model} (ONNX, onnxruntime)",
        "root_motion": ROOT_MOTION[root_motion].format(fov=fov_deg),
        "smoothing": f"Savitzky-Golay, window {window} samples, order 2",
        "presence_threshold": presence_threshold,
        "visibility_threshold": visibility_threshold,
    }
    n_takes = 0
    for tr in tracks:
        arr = vp.stack_track(tr)
        t = times_a[arr["frame"]]
        for a, b in clipops.present_runs(arr["score"] > 0, t, max_gap_s):
            sl = slice(a, b)
            vis, pres = arr["visibility"][sl], arr["presence"][sl]
            usable = usable_mask(vis, pres, presence_threshold, visibility_threshold)
            world = smooth(gate(arr["world"][sl], usable), window)
            root = None
            if root_motion in ("ground", "image"):  # the scale fit uses the unoccluded points only
                root = weak_perspective_root(
                    arr["xy"][sl], arr["world"][sl], usable & (vis >= 0.5), width, height, fov_deg
                )
                if root_motion == "ground":
                    # camera y is down: the hips sit the lowest foot's depth below them above the floor
                    root[:, 1] = -ground_height(world)
                root = smooth(root, window)
            for c, d, pts, dropped in complete_runs(body_points(world, root), t[sl]):
                tt = t[sl][c:d]
                if tt[-1] - tt[0] < min_track_s:
                    continue
                seen = arr["score"][sl][c:d] > 0
                meta = {
                    **common,
                    "person": tr.id,
                    "frame_range": [int(round(tt[0] * fps)), int(round(tt[-1] * fps))],
                    "mean_visibility": float(vis[c:d][seen][:, :33].mean()),
                    "mean_pose_score": float(arr["score"][sl][c:d][seen].mean()),
                    "lost_frames": int((~seen).sum()),
                    # share of (frame, body landmark) the model calls occluded: kept, but less exact
                    "occluded_fraction": float((vis[c:d][seen][:, :33] < 0.5).mean()),
                    "points_dropped": dropped,
                }
                prov = Provenance(
                    source="video",
                    dataset=path.parent.name or "video",
                    source_path=str(path),
                    source_sha256=sha,
                    **label_provenance(labels),
                    track=n_takes,
                    meta=meta,
                )
                warnings = (
                    [f"track {n_takes}: no usable {', '.join(dropped)} (unseen too long); retargeted without"]
                    if dropped
                    else []
                ) + list(labels.get("warnings", []))  # a label sidecar that could not be used
                n_takes += 1
                yield Take(points=pts, times=tt, source_fps=eff_fps, provenance=prov, warnings=warnings)
    if n_takes == 0:
        raise AdapterError(
            path,
            f"no person tracked for {min_track_s:g} s or more in {info['sampled']} sampled frames "
            f"({len(tracks)} detection track(s), all shorter or incomplete)",
        )


# On Ray, video files go to actors that create their onnxruntime sessions once (and get a GPU
# when the cluster has one): see pipeline/executors.py.
RAY_ACTOR = {"num_cpus": 2, "gpu": True}


def model_files(options: dict) -> list[Path]:
    """The detector and landmark models a read with these options uses (where they are found)."""
    names = [vm.DETECTOR, vm.LANDMARK.get(options.get("landmark_model") or "lite", "")]
    return [vm.find_model(n, options.get("models_dir")) or Path(n) for n in names]


def video_memory(size: int) -> int:
    """Frames are decoded and sampled one at a time: the bound is the models, the sampled tracks and
    the decoder, not a multiple of the compressed file."""
    return 3 * 2**30 + 2 * int(size)


ADAPTER = register(
    Adapter(name="video", extensions=EXTENSIONS, read=read_takes, dependencies=model_files, memory=video_memory)
)
