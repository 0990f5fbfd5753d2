"""2D keypoints -> 3D canonical joints: a small temporal lifter trained on the project's own clips.

Data: canonical clips from built shards, joint positions by forward kinematics (21 joints + 5 end
sites).  Each training sample is a window of `window` frames at the clips' own 5 fps (no
resampling: the adapter samples its 2D input to the same rate by time, so the model sees the
frame spacing it was trained on).  The window is seen through a random virtual camera - yaw all
around the person, pitch -10..+30 deg, distance 2.5-8 m, field of view 40-80 deg, a little roll
and aim jitter so the person is off-centre - and perspective-projected to OpenPose COCO-18 points.

COCO-18 points from the canonical skeleton: shoulders, elbows, wrists, hips, knees, ankles are
the matching canonical joints (Arm, ForeArm, Hand, UpLeg, Leg, Foot); Neck is the canonical Neck,
which sits at shoulder height like OpenPose's.  The face has no canonical joints, so nose, eyes
and ears are placed in the Head joint's frame (the Head joint is at chin height, its +Y runs to
the crown end site, +Z is the face's forward): offsets from adult head proportions, see
`FACE_OFFSETS` - an approximation, good to a couple of centimetres.

2D normalisation (`normalise_2d`): each frame is centred on its hip midpoint; the whole window is
divided by one scale, the median over its frames of the RMS distance of the seen points from the
hips (a person's size in pixels, whatever the camera distance or focal length; the torso length
was tried first and collapses when the torso points at the camera, which gave rare frames with
errors of metres).  The hip track relative to the window's
centre frame is an extra input (motion cues).  Noise (Gaussian, 0-3 % of the torso length per
window) and dropout (each point off with a per-window rate of 0-15 %, confidence 0, position 0)
are added; the hips and neck are never dropped in training, and the adapter bridges or cuts
frames without them.

Output: the centre frame's 25 non-root points (20 joints + 5 end sites), metres, relative to the
hips, in an *upright camera frame*: Y is world up, X the camera's horizontal right, Z horizontal
towards the camera (the camera's yaw kept, its pitch and roll removed).  A person facing the
camera faces +Z with their left at +X, as in the video adapter; retargeting needs nothing else.

Model: VideoPose3D-like but tiny - the flattened window through a linear layer and two residual
blocks (ReLU, dropout), 25 x 3 out; trained with MPJPE loss (Adam), exported to ONNX, and run
through onnxruntime (`Lifter`), so the adapter needs no torch.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from animgan.adapters.lifter import Lifter
from animgan.core import skeleton as sk
from animgan.core.files import atomic_path, atomic_write_json
from animgan.ops.cameras import clip_points, coco18_from_points, random_cameras
from animgan.ops.pose2d import (
    FPS,
    HIP_L,
    HIP_R,
    INPUT_NAME,
    MIRROR_KP,
    MIRROR_POINTS,
    N_KP,
    N_OUT,
    NECK,
    NEVER_DROPPED,
    OUTPUT_NAME,
    OUTPUT_POINTS,
    normalise_2d,
    windows,
)


@dataclass
class LifterConfig:
    window: int = 9  # frames at 5 fps: 1.6 s of context
    hidden: int = 512
    blocks: int = 2
    dropout: float = 0.25
    lr: float = 1e-3
    epochs: int = 40
    batch_size: int = 512
    cameras_per_frame: int = 1  # fresh random cameras every epoch
    mirror: bool = True  # also train on every clip mirrored left-right
    max_noise: float = 0.03  # 2D noise sigma, fraction of the torso length
    max_dropout: float = 0.15
    seed: int = 0


@dataclass
class LifterReport:
    train_frames: int  # frames of the train-split clips (each also seen mirrored)
    eval_frames: int
    mpjpe_mm: float  # held-out clips and cameras, half the training's maximum noise and dropout
    mpjpe_clean_mm: float  # held-out clips and cameras, exact 2D
    mpjpe_joints_mm: float  # the 20 non-root canonical joints only (no end sites), noisy input
    pa_mpjpe_mm: float  # after a rigid (rotation) Procrustes fit per frame, noisy input
    mpjpe_median_mm: float  # per-frame MPJPE distribution, noisy input
    mpjpe_p90_mm: float
    seconds: float
    config: dict = field(default_factory=dict)
    eval_split: str = "val+test"


# ------------------------------------------------------------------------------ data
@dataclass
class LiftingData:
    """Every frame of a set of clips: 3D points, COCO-18 in 3D, and window indices."""

    points: np.ndarray  # (F, 26, 3)
    coco: np.ndarray  # (F, 18, 3)
    index: np.ndarray  # (F, W) global frame indices of each frame's window


def lifting_data(clips: list, window: int, mirror: bool = False) -> LiftingData:
    """With `mirror`, every clip is also added mirrored left-right (twice the poses)."""
    pts, coco, idx, offset = [], [], [], 0
    flip = np.array([-1.0, 1.0, 1.0])
    for c in clips:
        p = clip_points(c.rotations, c.root_position)
        k = coco18_from_points(p, c.rotations)
        for pp, kk in ((p, k), (p[:, MIRROR_POINTS] * flip, k[:, MIRROR_KP] * flip))[: 1 + mirror]:
            pts.append(pp)
            coco.append(kk)
            idx.append(windows(len(pp), window) + offset)
            offset += len(pp)
    if not pts:
        return LiftingData(np.zeros((0, 26, 3)), np.zeros((0, N_KP, 3)), np.zeros((0, window), int))
    return LiftingData(np.concatenate(pts), np.concatenate(coco), np.concatenate(idx))


def make_samples(
    data: LiftingData, rng: np.random.Generator, noise: float | None, dropout: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """One random camera per window -> (inputs (F, W, 56), targets (F, 25, 3)).  `noise` and
    `dropout` are maxima (each window draws its own level up to them); None or 0 = exact."""
    centre = data.index[:, data.index.shape[1] // 2]
    hips = data.points[centre, 0]
    cams = random_cameras(hips, rng)
    kp3 = data.coco[data.index]  # (F, W, 18, 3)
    uv = cams.project(kp3)
    n: int = uv.shape[0]
    w: int = uv.shape[1]
    conf = np.ones((n, w, N_KP))
    if noise:
        hip_uv = 0.5 * (uv[:, :, HIP_L] + uv[:, :, HIP_R])
        torso = np.median(np.linalg.norm(uv[:, :, NECK] - hip_uv, axis=-1), axis=1)
        sigma = rng.uniform(0, noise, n) * torso
        uv = uv + rng.normal(size=uv.shape) * sigma[:, None, None, None]
    if dropout:
        rate = rng.uniform(0, dropout, n)[:, None, None]
        drop = rng.random((n, w, N_KP)) < rate
        drop[..., list(NEVER_DROPPED)] = False
        conf[drop] = 0.0
        uv[drop] = 0.0
    x = normalise_2d(np.concatenate([uv, conf[..., None]], axis=-1))
    rel = data.points[centre, 1:] - hips[:, None]
    y = np.einsum("nij,nkj->nki", cams.upright(), rel).astype(np.float32)
    return x, y


def load_clips(shards_dirs: list[str | Path]) -> list:
    from animgan.pipeline.rows import table_to_clips
    from animgan.schemas import manifest as mf

    clips = []
    for d in shards_dirs:
        clips += table_to_clips(mf.read_table(Path(d)))
    return [c for c in clips if c.n_frames >= 2]


# ------------------------------------------------------------------------------ model
def torch_model(cfg: LifterConfig):
    import torch
    from torch import nn

    in_dim = cfg.window * (N_KP * 3 + 2)

    class Block(nn.Module):
        def __init__(self):
            super().__init__()
            self.f = nn.Sequential(
                nn.Linear(cfg.hidden, cfg.hidden),
                nn.ReLU(),
                nn.Dropout(cfg.dropout),
                nn.Linear(cfg.hidden, cfg.hidden),
                nn.ReLU(),
                nn.Dropout(cfg.dropout),
            )

        def forward(self, x):
            return x + self.f(x)

    class TinyLifter(nn.Module):
        def __init__(self):
            super().__init__()
            self.inp = nn.Sequential(nn.Linear(in_dim, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout))
            self.blocks = nn.Sequential(*[Block() for _ in range(cfg.blocks)])
            self.out = nn.Linear(cfg.hidden, N_OUT * 3)

        def forward(self, x):
            h = self.blocks(self.inp(x.flatten(1)))
            return self.out(h).view(-1, N_OUT, 3)

    torch.manual_seed(cfg.seed)
    return TinyLifter()


def mpjpe(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-frame mean joint error (metres) of hip-relative points (N, K, 3)."""
    return np.linalg.norm(pred - true, axis=-1).mean(axis=-1)


def procrustes_rotation_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-frame mean error after the best rotation about the hips (Kabsch, no scale)."""
    h = np.einsum("nki,nkj->nij", pred, true)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, -1] *= d[:, None]
    r = u @ vt  # pred @ r ~ true
    return mpjpe(np.einsum("nki,nij->nkj", pred, r), true)


def train_lifter(
    shards_dirs: list[str | Path],
    out_path: str | Path,
    epochs: int | None = None,
    seed: int = 0,
    cfg: LifterConfig | None = None,
    progress: bool = False,
    clips: list | None = None,
    max_eval_frames: int = 20000,
) -> LifterReport:
    """Train on the train split of the clips in `shards_dirs`, export ONNX to `out_path` (a JSON
    report beside it), evaluate on the val+test clips with held-out cameras."""
    import torch

    cfg = cfg or LifterConfig()
    if epochs is not None:
        cfg.epochs = epochs
    cfg.seed = seed
    t0 = time.time()
    torch.manual_seed(seed)
    torch.set_num_threads(1)  # small model; two threads on a busy 2-core machine were 10x slower
    clips = clips if clips is not None else load_clips(shards_dirs)
    train_clips = [c for c in clips if c.split == "train"]
    eval_clips = [c for c in clips if c.split != "train"] or train_clips[-max(1, len(train_clips) // 10) :]
    if not train_clips:
        raise ValueError("no training clips in " + ", ".join(map(str, shards_dirs)))
    train = lifting_data(train_clips, cfg.window, mirror=cfg.mirror)
    held = lifting_data(eval_clips, cfg.window)
    model = torch_model(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, cfg.epochs))
    rng = np.random.default_rng(seed)
    it = range(cfg.epochs)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="lifter", unit="epoch")
    for _ in it:
        model.train()
        xs, ys = zip(*(make_samples(train, rng, cfg.max_noise, cfg.max_dropout) for _ in range(cfg.cameras_per_frame)))
        x, y = torch.from_numpy(np.concatenate(xs)), torch.from_numpy(np.concatenate(ys))
        perm = torch.from_numpy(rng.permutation(len(x)))
        for i in range(0, len(x), cfg.batch_size):
            b = perm[i : i + cfg.batch_size]
            loss = (model(x[b]) - y[b]).norm(dim=-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        sched.step()
    model.eval()
    out_path = Path(out_path)
    export_onnx(model, cfg, out_path)
    lifter = Lifter(out_path)
    # Held-out cameras: a generator the training never drew from.
    if len(held.index) > max_eval_frames:
        keep = np.random.default_rng(seed + 7).choice(len(held.index), max_eval_frames, replace=False)
        held = LiftingData(held.points, held.coco, held.index[np.sort(keep)])
    # The same held-out cameras (same seed, cameras drawn first) with and without 2D noise.
    xn, yn = make_samples(held, np.random.default_rng(10_000 + seed), cfg.max_noise / 2, cfg.max_dropout / 2)
    xc, yc = make_samples(held, np.random.default_rng(10_000 + seed), None, None)
    pn, pc = lifter.run(xn), lifter.run(xc)
    joints = slice(0, sk.N_JOINTS - 1)
    en = mpjpe(pn, yn) * 1000
    report = LifterReport(
        train_frames=int(sum(c.n_frames for c in train_clips)),
        eval_frames=int(len(held.index)),
        mpjpe_mm=float(en.mean()),
        mpjpe_clean_mm=float(mpjpe(pc, yc).mean() * 1000),
        mpjpe_median_mm=float(np.median(en)),
        mpjpe_p90_mm=float(np.percentile(en, 90)),
        mpjpe_joints_mm=float(mpjpe(pn[:, joints], yn[:, joints]).mean() * 1000),
        pa_mpjpe_mm=float(procrustes_rotation_error(pn, yn).mean() * 1000),
        seconds=round(time.time() - t0, 2),
        config=asdict(cfg),
    )
    atomic_write_json(out_path.with_suffix(".json"), asdict(report))
    return report


def export_onnx(model, cfg: LifterConfig, path: Path) -> None:
    """ONNX with the window, rate and point names in its metadata, written atomically."""
    import onnx
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(2, cfg.window, N_KP * 3 + 2)
    with atomic_path(path) as tmp:  # the exporter and onnx.save take a file name
        torch.onnx.export(
            model,
            (dummy,),
            str(tmp),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "n"}, OUTPUT_NAME: {0: "n"}},
            opset_version=17,
            dynamo=False,
        )
        m = onnx.load(str(tmp))
        meta = {
            "animgan": "lifter",
            "window": str(cfg.window),
            "fps": str(FPS),
            "input_layout": "coco18",
            "output_points": ",".join(OUTPUT_POINTS),
            "output_frame": "upright camera: X right, Y up, Z to camera",
        }
        for k, v in meta.items():
            m.metadata_props.add(key=k, value=v)
        onnx.save(m, str(tmp))
