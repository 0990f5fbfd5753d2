"""The trainer's settings (`TrainConfig`), the per-model defaults that fill the unset ones, and
what older checkpoints did before a setting existed."""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields
from typing import TypeVar

log = logging.getLogger("animgan.train")


@dataclass
class TrainConfig:
    model: str = "stc"  # "stc" (reference-conditioned) or "cgan" (label-conditioned)
    label_field: str = "label"  # the C-GAN's condition: "label" (content/action) or "style"
    epochs: int = 30
    batch_size: int = 32
    frames: int = 32  # training window T in frames of the data (6.4 s at 5 fps)
    seed: int = 0
    device: str = "cpu"
    threads: int = 1  # small networks: one thread is fastest on a busy machine
    g_hidden: int = 64
    g_skip: bool = True  # condition + noise also go straight to G's output layer
    g_input: str | None = None  # "reference": G turns the reference's rotations; "codes": pose codes only
    noise: str | None = None  # "smooth", "clip" (one draw) or "frame" (iid); None: MODEL_DEFAULTS
    d_channels: int = 16  # 16 -> 32 channels: ~4x cheaper than 32 -> 64 on a CPU
    dropout: float | None = None  # G (paper: 0.5 in G and D); None: MODEL_DEFAULTS
    d_dropout: float = 0.1  # D: docs/research-log.md#optimisers (0.5 kept D from learning)
    kt: int = 5
    lambda1: float = 1.0
    lambda2: float = 0.0  # chosen on val (docs/research-log.md#lambda-sweep)
    g_lr: float = 1e-3
    g_beta1: float = 0.5
    g_beta2: float = 0.999
    g_lr_end: float = 0.1
    lr_decay_epochs: int = 100
    d_lr: float | None = None  # None: MODEL_DEFAULTS (STC-GAN: the paper's 0.01)
    d_optim: str | None = None  # "sgd" (paper) or "adam" (betas g_beta1, g_beta2)
    d_cond: str | None = None  # how D takes its condition: "concat" or "projection"
    ms_weight: float | None = None  # weight of the diversity (mode-seeking) term
    ms_target: float = 0.0  # m; 0 = REFERENCE_SPREAD_M (STC-GAN) or the same-label spread (C-GAN)
    ms_form: str = "joints"  # STC-GAN's diversity hinge: over all joints, or one per body part ("parts")
    cond_form: str = "sample"  # L_ST holds each "sample" to the reference, or the "mean" of two (an offset only)
    root_m: float = 0.0  # STC-GAN: G may move the reference's root by up to this many metres per axis
    foot_weight: float | None = None  # weight of the foot-contact term (STC-GAN with g_input "reference")
    aux_weight: float | None = None  # AC-GAN: D also names the label of what it sees; G must carry its condition's
    d_momentum: float = 0.9  # ST-GCN's SGD momentum (the paper names none)
    d_decay_every: int = 10  # paper: 10% every ten epochs
    d_decay: float = 0.9
    real_low: float = 0.8
    real_high: float = 1.0
    flip_prob: float = 0.05
    neg_weight: float = 0.5
    main_joint_mix: float = 0.25  # share of equal weights blended into the ST-NBNN joint weights
    phi_scale: float = 0.0  # m^2 dividing phi; 0 = the train split's pose spread (set at start)
    neg_batch: int = 8
    max_steps_per_epoch: int = 0  # 0 = the whole epoch (tests use a few steps)
    embedding: str | None = None  # default OUT/embedding/pose_embedding.onnx
    shards: str | None = None  # the data set trained on (set by train)
    progress: bool = True
    tensorboard: bool = True

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """A checkpoint's config; settings it predates take the values it was trained with."""
        names = {f.name for f in fields(cls)}
        return cls(**{**BEFORE_SETTING, **{k: v for k, v in d.items() if k in names}})


# Settings that differ between the two models (a None in TrainConfig takes these;
# docs/research-log.md#cgan-settings).  STC-GAN keeps the paper's discriminator (SGD 0.01) and G
# dropout.  Its generator turns the reference's rotations (g_input), with one noise draw per clip:
# the reference already brings the motion, and a noise path that moves adds speed a still
# reference does not have; the C-GAN keeps the smooth path (docs/research-log.md#noise and
# #stc-reference).
MODEL_DEFAULTS = {
    "stc": {
        "noise": "clip",
        "dropout": 0.5,
        "d_lr": 0.01,
        "d_optim": "sgd",
        "d_cond": "concat",
        "g_input": "reference",
        "ms_weight": 2.0,
        "foot_weight": 10.0,
        "aux_weight": 1.0,
    },
    "cgan": {
        "noise": "smooth",
        "dropout": 0.0,
        "d_lr": 2e-4,
        "d_optim": "adam",
        "d_cond": "projection",
        "g_input": "codes",
        "ms_weight": 1.0,
        "foot_weight": 0.0,
        "aux_weight": 0.0,
    },
}
G_INPUTS = ("codes", "reference")
NOISE_MODES = ("clip", "frame", "smooth")  # networks.sample_noise
D_COND_MODES = ("concat", "projection", "frames")  # networks.Discriminator
LABEL_FIELDS = ("label", "style")  # what a C-GAN / recogniser may be conditioned on
MS_FORMS = ("joints", "parts")
COND_FORMS = ("sample", "mean")

# STC-GAN's diversity target: two samples of one reference pushed apart until their mean joint
# distance (hip-relative, as model/novelty.py measures sample_spread) reaches this.
REFERENCE_SPREAD_M = 0.10


# What runs saved before a setting existed did (so their checkpoints load and resume unchanged).
BEFORE_SETTING = {
    "g_skip": False,
    "phi_scale": 1.0,
    "label_field": "label",
    "noise": "frame",
    "d_optim": "sgd",
    "d_cond": "concat",
    "ms_weight": 0.0,
    "g_input": "codes",
    "foot_weight": 0.0,
    "aux_weight": 0.0,
}


def settle_config(cfg: TrainConfig, pose_spread: float, label_spread: float = 0.0) -> TrainConfig:
    """Fill the settings a fresh run takes from its data: phi's scale (the train split's
    pose spread, `data.pose_spread`), the diversity target (`data.label_spread`), the noise
    mode and the per-model defaults (MODEL_DEFAULTS).  They are then kept in the checkpoint,
    so a resumed run uses the same."""
    if cfg.phi_scale <= 0:
        cfg.phi_scale = float(pose_spread)
    for k, v in MODEL_DEFAULTS[cfg.model].items():
        if getattr(cfg, k) is None:
            setattr(cfg, k, v)
    if cfg.g_input == "reference" and cfg.model != "stc":
        raise ValueError("g_input 'reference' is STC-GAN's: the C-GAN has no reference clip")
    if settled(cfg.ms_weight, "ms_weight") > 0 and cfg.ms_target <= 0:
        if cfg.g_input == "reference":
            cfg.ms_target = REFERENCE_SPREAD_M
        elif label_spread > 0:
            cfg.ms_target = float(label_spread)
        else:  # no label with two clips: nothing says how far apart two samples should be
            log.warning("no label has two train clips: training without the diversity term")
            cfg.ms_weight = 0.0
    return cfg


_T = TypeVar("_T")


def settled(value: _T | None, name: str) -> _T:
    # a setting that settle_config fills (None before), with require_settled's error where it is unset
    if value is None:
        raise ValueError(f"config not settled ({name} unset): call settle_config(cfg, pose_spread, label_spread) first")
    return value


def require_settled(cfg: TrainConfig) -> None:
    missing = [k for k in MODEL_DEFAULTS[cfg.model] if getattr(cfg, k) is None]
    if not missing and settled(cfg.ms_weight, "ms_weight") > 0 and cfg.ms_target <= 0:
        missing = ["ms_target"]
    if missing or cfg.phi_scale <= 0:
        raise ValueError(
            f"config not settled ({', '.join(missing) or 'phi_scale'} unset): "
            "call settle_config(cfg, pose_spread, label_spread) first"
        )
