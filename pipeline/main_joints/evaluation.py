"""ST-NBNN against its baselines (NBNN on the same references, 1-NN on a resampled whole-clip
descriptor): accuracy on held-out splits (`evaluate`) or take-grouped K-fold (`cross_validate`),
and the labelled training set both use."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from sklearn.neighbors import KNeighborsClassifier

from animgan.core import skeleton as sk
from animgan.core.motion import Clip
from animgan.pipeline.main_joints.descriptors import Config, hips_relative_positions
from animgan.pipeline.main_joints.model import Model, fit, main_joint_set, scores


def resampled_descriptor(clip: Clip, n_frames: int = 32) -> np.ndarray:
    """Baseline descriptor: hips-relative positions linearly resampled to `n_frames`, flattened."""
    p = hips_relative_positions(clip).reshape(clip.n_frames, -1)
    t = np.linspace(0, len(p) - 1, n_frames)
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, len(p) - 1)
    a = (t - lo)[:, None]
    return ((1 - a) * p[lo] + a * p[hi]).reshape(-1)


def one_nn_baseline(train: Sequence[Clip], train_labels: Sequence[str], test: Sequence[Clip]) -> list[str]:
    knn = KNeighborsClassifier(n_neighbors=1).fit(
        np.stack([resampled_descriptor(c) for c in train]), np.asarray(train_labels, dtype=str)
    )
    return [str(x) for x in knn.predict(np.stack([resampled_descriptor(c) for c in test]))] if len(test) else []


def take_key(clip: Clip) -> str:
    return f"{clip.provenance.source_sha256}:{clip.provenance.track}"


def _label(clip: Clip, field: str) -> str | None:
    if field not in ("label", "style"):
        raise ValueError(f"label field must be 'label' or 'style', not {field!r}")
    return getattr(clip.provenance, field)


def training_set(
    clips: Sequence[Clip], label_field: str, splits: Sequence[str] = ("train",)
) -> tuple[list[Clip], list[str], list[str]]:
    """The labelled clips of `splits`, less classes whose clips come from fewer than two takes
    (leave-one-take-out needs another take of the class): (clips, labels, dropped classes)."""
    labelled = [(c, lb) for c in clips if c.split in splits and (lb := _label(c, label_field)) is not None]
    takes: dict[str, set[str]] = {}
    for c, lb in labelled:
        takes.setdefault(lb, set()).add(take_key(c))
    keep = {lb for lb, t in takes.items() if len(t) >= 2}
    train = [(c, lb) for c, lb in labelled if lb in keep]
    return [c for c, _ in train], [lb for _, lb in train], sorted(set(takes) - keep)


def _compare(
    train: list[Clip], y_train: list[str], test: Sequence[Clip], label_field: str, cfg: Config
) -> tuple[dict[str, np.ndarray], np.ndarray, Model | None]:
    """Predictions of the three methods on the test clips whose class is in the training set."""
    keep = set(y_train)
    test = [c for c in test if _label(c, label_field) in keep]
    y_test = np.asarray([_label(c, label_field) for c in test], dtype=str)
    if len(keep) < 2 or not test:
        return {}, y_test, None
    model = fit(train, y_train, cfg, groups=[take_key(c) for c in train])
    s, dist = scores(model, test)
    return (
        {
            "stnbnn": model.classes[s.argmax(axis=1)],
            "nbnn": model.classes[dist.argmin(axis=1)],
            "1nn": np.asarray(one_nn_baseline(train, y_train, test), dtype=str),
        },
        y_test,
        model,
    )


def _accuracies(pred: dict[str, np.ndarray], truth: np.ndarray) -> dict:
    if not len(truth):
        return {"error": "fewer than two usable classes or no evaluation clips"}
    return {
        "majority_rate": float(np.max(np.unique(truth, return_counts=True)[1]) / len(truth)),
        **{f"acc_{k}": float(np.mean(v == truth)) for k, v in pred.items()},
    }


def evaluate(
    clips: Sequence[Clip],
    label_field: str = "label",
    config: Config | None = None,
    eval_splits: Sequence[str] = ("val",),
) -> dict:
    """Train on the `train` split, report accuracy on `eval_splits` of ST-NBNN, NBNN (same
    references, no learning) and a 1-NN baseline on the resampled whole-clip descriptor.
    Clips without a label are dropped, so are classes `training_set` drops, and evaluation clips
    of classes with no training clips (no method could name them)."""
    cfg = config or Config()
    train, y_train, dropped = training_set(clips, label_field)
    pred, truth, model = _compare(train, y_train, [c for c in clips if c.split in eval_splits], label_field, cfg)
    report = {
        "label_field": label_field,
        "eval_splits": list(eval_splits),
        "n_train": len(train),
        "n_eval": len(truth),
        "classes": sorted(set(y_train)),
        "uniform_chance": 1.0 / max(len(set(y_train)), 1),
        "dropped_classes": dropped,
        "config": asdict(cfg),
        **_accuracies(pred, truth),
    }
    if model is not None:
        report["main_joints_per_class"] = {
            str(cl): [sk.JOINTS[j] for j in main_joint_set(w, cfg.top_k, cfg.threshold)]
            for cl, w in zip(model.classes, model.joint_weights)
        }
    return report


def cross_validate(
    clips: Sequence[Clip], label_field: str = "label", config: Config | None = None, folds: int = 5
) -> dict:
    """Take-grouped, class-stratified K-fold over every labelled clip, ignoring the `split`
    column: for corpora whose val/test splits hold a handful of clips.  Accuracies are pooled
    over the folds (StratifiedGroupKFold without shuffling: deterministic)."""
    from sklearn.model_selection import StratifiedGroupKFold

    cfg = config or Config()
    labelled = [c for c in clips if _label(c, label_field) is not None]
    y = np.asarray([_label(c, label_field) for c in labelled], dtype=str)
    groups = np.asarray([take_key(c) for c in labelled])
    preds: dict[str, list[np.ndarray]] = {}
    truths = []
    for tr, te in StratifiedGroupKFold(n_splits=folds).split(np.zeros(len(y)), y, groups):
        fold_train = [replace(labelled[i], split="train") for i in tr]
        train, y_train, _ = training_set(fold_train, label_field)
        pred, truth, _ = _compare(train, y_train, [labelled[i] for i in te], label_field, cfg)
        for k, v in pred.items():
            preds.setdefault(k, []).append(v)
        truths.append(truth if pred else np.zeros(0, str))
    truth = np.concatenate(truths) if truths else np.zeros(0, str)
    return {
        "label_field": label_field,
        "folds": folds,
        "n_clips": len(labelled),
        "n_eval": len(truth),
        "n_classes": len(set(y)),
        "uniform_chance": 1.0 / max(len(set(y)), 1),
        "config": asdict(cfg),
        **_accuracies({k: np.concatenate(v) for k, v in preds.items()}, truth),
    }


def load_clips(shards: str | Path) -> list[Clip]:
    from animgan.pipeline.rows import table_to_clips
    from animgan.schemas.manifest import read_table

    return table_to_clips(read_table(Path(shards)))
