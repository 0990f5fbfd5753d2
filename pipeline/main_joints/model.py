"""Fitting and applying ST-NBNN (docs/algorithms.md#st-nbnn-steps, steps 4-7): exact nearest-neighbour
stage distances, the bilinear classifier's learning (`fit`), scores and predicted main joints
(`predict`), and the fitted `Model`'s file format."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import pyarrow as pa
from scipy.optimize import minimize
from sklearn.neighbors import NearestNeighbors
from sklearn.svm import LinearSVC

from animgan.core import skeleton as sk
from animgan.core.files import atomic_open
from animgan.core.motion import Clip
from animgan.pipeline.main_joints.descriptors import (
    Config,
    J,
    hips_relative_positions,
    joint_of_dim,
    snippets,
    stage_snippets,
)

FORMAT_VERSION = 1


@dataclass
class Model:
    """A fitted ST-NBNN: plain numpy arrays (NBNN is non-parametric, so the references are kept)."""

    classes: np.ndarray  # (C,) str
    refs: np.ndarray  # (R, D) float32: every training snippet
    ref_class: np.ndarray  # (R,) int32 index into classes
    u: np.ndarray  # (C, D) spatial weights
    v: np.ndarray  # (C, N) temporal-stage weights (>= 0, sum N)
    b: np.ndarray  # (C,) bias of the temporal step
    joint_weights: np.ndarray  # (C, 21) per-class joint importance (>= 0, sum 1)
    config: Config

    def save(self, path: str | Path) -> None:
        """.npz without object arrays (loadable with allow_pickle=False)."""
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "config"}
        arrays["classes"] = np.asarray(self.classes, dtype=str)
        meta = json.dumps({"format_version": FORMAT_VERSION, "config": asdict(self.config)})
        with atomic_open(path, "wb") as fh:  # a file handle: np.savez would append ".npz" to a bare name
            np.savez_compressed(fh, meta=np.array(meta), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Model:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format_version") != FORMAT_VERSION:
                raise ValueError(f"{path}: model format {meta.get('format_version')!r}, expected {FORMAT_VERSION}")
            missing = [f.name for f in fields(cls) if f.name != "config" and f.name not in z.files]
            if missing:
                raise ValueError(f"{path}: not an ST-NBNN model file (missing {', '.join(missing)})")
            kw = {f.name: z[f.name] for f in fields(cls) if f.name != "config"}
        model = cls(config=Config(**meta["config"]), **kw)
        n_cls, d = len(model.classes), 2 * model.config.snippet_len * J * 3
        if (
            model.refs.shape[1:] != (d,)
            or model.u.shape != (n_cls, d)
            or len(model.ref_class) != len(model.refs)
            or model.v.shape != (n_cls, model.config.n_stages)
            or model.joint_weights.shape != (n_cls, J)
        ):
            raise ValueError(f"{path}: array shapes do not fit the model's configuration")
        return model


# ----------------------------------------------------------------------------------------- distances


def _nearest(
    refs: np.ndarray, ref_group: np.ndarray, queries: np.ndarray, query_group: np.ndarray | None
) -> np.ndarray:
    """Index (into refs) of each query's exact nearest reference, skipping references of the
    query's own group.  Exact brute-force search: a k-d tree gives no speed-up in D ~ 1260 and
    scikit-learn's 'auto' picks brute force there anyway; eps 0 as in the demo."""
    if query_group is None or not len(queries):
        k_max = 1
    else:
        # enough neighbours that a query whose whole group precedes the first outsider still finds one
        _, counts = np.unique(ref_group, return_counts=True)
        own = np.isin(query_group, ref_group)
        k_max = 1 + (int(counts.max()) if own.any() else 0)
    k_max = min(k_max, len(refs))
    nn = NearestNeighbors(n_neighbors=k_max, algorithm="brute").fit(refs)
    _, idx = nn.kneighbors(queries)
    if query_group is None:
        return idx[:, 0]
    ok = ref_group[idx] != query_group[:, None]
    if not ok.any(axis=1).all():
        raise ValueError("a class has references from one take only: leave-one-take-out finds no neighbour")
    return idx[np.arange(len(idx)), ok.argmax(axis=1)]


def stage_neighbours(
    model_refs: np.ndarray,
    ref_class: np.ndarray,
    ref_group: np.ndarray | None,
    stages: np.ndarray,
    groups: np.ndarray | None,
    n_classes: int,
) -> np.ndarray:
    """(n, C, N) index of the nearest reference of class c to stage s of clip i."""
    n, n_st, d = stages.shape
    q = stages.reshape(-1, d)
    qg = None if groups is None else np.repeat(groups, n_st)
    out = np.empty((n_classes, n * n_st), dtype=np.int64)
    for c in range(n_classes):
        members = np.flatnonzero(ref_class == c)
        rg = ref_group[members] if ref_group is not None else np.zeros(len(members), np.int64)
        out[c] = members[_nearest(model_refs[members], rg, q, qg)]
    return out.reshape(n_classes, n, n_st).transpose(1, 0, 2)


def stage_matrix(stages: np.ndarray, refs: np.ndarray, nn_c: np.ndarray) -> np.ndarray:
    """(n, N, D) per-dimension squared differences to the class's nearest references (X_c^T)."""
    diff = stages.astype(np.float64) - refs[nn_c].astype(np.float64)
    return diff * diff


def stage_distances(stages: np.ndarray, refs: np.ndarray, nn: np.ndarray) -> np.ndarray:
    """(n, C, N) squared distance of each stage to its nearest reference of each class
    (= the sum of that stage's column of X_c), one class at a time to bound memory."""
    out = np.empty(nn.shape)
    for c in range(nn.shape[1]):
        out[:, c] = stage_matrix(stages, refs, nn[:, c]).sum(axis=2)
    return out


def sample_means(dist: np.ndarray, n_dims: int) -> np.ndarray:
    """m_i: mean of sample i's matrices over every class, stage and dimension (stm_train.m)."""
    return dist.sum(axis=(1, 2)) / (dist.shape[1] * dist.shape[2] * n_dims)


# ----------------------------------------------------------------------------------------- learning


def _svm_u(features: np.ndarray, y: np.ndarray, cfg: Config) -> np.ndarray:
    """liblinear `-s 2 -c C -w1 weight -w-1 1`, no bias (learn_weight.m)."""
    svm = LinearSVC(
        C=cfg.penalty,
        loss="squared_hinge",
        penalty="l2",
        dual=False,
        fit_intercept=False,
        class_weight={1: cfg.pos_weight, -1: 1.0},
        tol=cfg.svm_tol,
        max_iter=cfg.svm_max_iter,
    )
    svm.fit(features, y)
    return svm.coef_[0].astype(np.float64)


def _qp_v(features: np.ndarray, y: np.ndarray, cfg: Config) -> tuple[np.ndarray, float]:
    """learn_weightT.m: min 1/2 |v|^2 + L sum_i C_i max(0, 1 - y_i (x_i.v + b))^2,
    v >= 0, sum v = N.  The squared hinge is C^1, so SLSQP with exact gradients solves it."""
    n, n_st = features.shape
    ci = cfg.penalty * np.where(y > 0, cfg.pos_weight, 1.0) * cfg.lam

    def f(z):
        v, b = z[:-1], z[-1]
        r = np.maximum(0.0, 1.0 - y * (features @ v + b))
        g_r = -2.0 * ci * r * y
        return 0.5 * v @ v + ci @ (r * r), np.concatenate([v + features.T @ g_r, [g_r.sum()]])

    z0 = np.concatenate([np.ones(n_st), [0.0]])
    cons = {"type": "eq", "fun": lambda z: z[:-1].sum() - n_st, "jac": lambda z: np.concatenate([np.ones(n_st), [0.0]])}
    res = minimize(
        f,
        z0,
        jac=True,
        method="SLSQP",
        bounds=[(0, None)] * n_st + [(None, None)],
        constraints=[cons],
        options={"maxiter": 500, "ftol": 1e-10},
    )
    v = np.clip(res.x[:-1], 0, None)
    v *= n_st / v.sum() if v.sum() > 0 else 1.0
    return v, float(res.x[-1])


def joint_contributions(x: np.ndarray, u: np.ndarray, v: np.ndarray, snippet_len: int) -> np.ndarray:
    """(n, 21) the part of each sample's class score that depends on the joint's distances:
    -sum_{d in joint} u_d (X_c v)_d, for X_c^T given as `x` (n, N, D)."""
    per_dim = -np.einsum("nsd,s,d->nd", x, v, u)
    jd = joint_of_dim(snippet_len)
    out = np.zeros((len(x), J))
    np.add.at(out.T, jd, per_dim.T)
    return out


def joint_importance(contrib: np.ndarray, positive: np.ndarray) -> np.ndarray:
    """(21,) joint weights of one class from its training samples' joint contributions.

    The sources leave step 7's aggregation open (docs/algorithms.md#st-nbnn-unverified).  Summing
    u over a joint's dimensions does not work: X~ = m - X, and where X is ~0 (joints near the hips) X~ is ~m, a
    per-sample constant that the bias-free SVM uses as an intercept, so those joints get large
    weights that say nothing about them.  Choice: weight of joint j = how much its distance-dependent
    part of the score separates the class from the rest, mean over the class's training samples
    minus mean over the others (their matrices are leave-one-take-out), clipped at 0, normalised to
    sum 1.  The Hips is the descriptor's origin (all-zero dimensions) and gets 0 by construction."""
    gap = contrib[positive].mean(axis=0) - contrib[~positive].mean(axis=0)
    w = np.clip(gap, 0, None)
    w[0] = 0.0
    tot = w.sum()
    return w / tot if tot > 0 else np.where(np.arange(J) > 0, 1.0 / (J - 1), 0.0)


def fit(
    train_clips: Sequence[Clip],
    labels: Sequence[str],
    config: Config | None = None,
    groups: Sequence[str] | None = None,
) -> Model:
    """Fit ST-NBNN.  `groups` (e.g. take ids) are left out together when a training clip's own
    matrix is built; default: each clip is its own group (the demo's leave-one-video-out)."""
    cfg = config or Config()
    if len(train_clips) != len(labels):
        raise ValueError("one label per clip")
    if any(lb is None for lb in labels):
        raise ValueError("every training clip needs a label")
    if groups is not None and len(groups) != len(train_clips):
        raise ValueError("one group per clip")
    classes, y = np.unique(np.asarray(labels, dtype=str), return_inverse=True)
    if len(classes) < 2:
        raise ValueError("ST-NBNN needs at least two classes")
    g = np.unique(
        np.asarray(groups if groups is not None else np.arange(len(train_clips)), dtype=str), return_inverse=True
    )[1]
    pos = [hips_relative_positions(c) for c in train_clips]
    ref_list = [snippets(p, cfg.snippet_len) for p in pos]
    refs = np.concatenate(ref_list)
    ref_class = np.repeat(y, [len(r) for r in ref_list]).astype(np.int32)
    ref_group = np.repeat(g, [len(r) for r in ref_list])
    stages = stage_snippets(pos, cfg)
    nn = stage_neighbours(refs, ref_class, ref_group, stages, g, len(classes))
    m = sample_means(stage_distances(stages, refs, nn), refs.shape[1])
    n_cls, n_st, d = len(classes), cfg.n_stages, refs.shape[1]
    u, v, b = np.zeros((n_cls, d)), np.ones((n_cls, n_st)), np.zeros(n_cls)
    jw = np.zeros((n_cls, J))
    for c in range(n_cls):
        xt = m[:, None, None] - stage_matrix(stages, refs, nn[:, c])  # (n, N, D): X~_c^T
        yc = np.where(y == c, 1, -1)
        vc, vb = np.ones(n_st), 0.0
        for _ in range(cfg.rounds):
            u[c] = _svm_u(np.einsum("nsd,s->nd", xt, vc) + vb, yc, cfg)  # get_xv.m
            vc, vb = _qp_v(np.einsum("nsd,d->ns", xt, u[c]), yc, cfg)  # get_ux.m (ub = 0)
        v[c], b[c] = vc, vb
        jw[c] = joint_importance(joint_contributions(m[:, None, None] - xt, u[c], vc, cfg.snippet_len), y == c)
    return Model(classes=classes, refs=refs, ref_class=ref_class, u=u, v=v, b=b, joint_weights=jw, config=cfg)


# ----------------------------------------------------------------------------------------- prediction


def _stages_and_neighbours(model: Model, clips: Sequence[Clip]) -> tuple[np.ndarray, np.ndarray]:
    stages = stage_snippets([hips_relative_positions(c) for c in clips], model.config)
    nn = stage_neighbours(model.refs, model.ref_class, None, stages, None, len(model.classes))
    return stages, nn


def scores(model: Model, clips: Sequence[Clip]) -> tuple[np.ndarray, np.ndarray]:
    """(ST-NBNN scores (n, C), higher = more likely; NBNN distances (n, C), lower = closer)."""
    if not len(clips):
        return np.zeros((0, len(model.classes))), np.zeros((0, len(model.classes)))
    stages, nn = _stages_and_neighbours(model, clips)
    dist = stage_distances(stages, model.refs, nn)
    m = sample_means(dist, model.refs.shape[1])
    out = np.empty((len(clips), len(model.classes)))
    for c in range(len(model.classes)):
        xt = m[:, None, None] - stage_matrix(stages, model.refs, nn[:, c])
        out[:, c] = np.einsum("nsd,d,s->n", xt, model.u[c], model.v[c]) + model.b[c]
    return out, dist.sum(axis=2)


def main_joint_set(weights: np.ndarray, top_k: int = 5, threshold: float | None = None) -> tuple[int, ...]:
    """Joint indices, strongest first: those with weight >= threshold, else the top k."""
    order = np.argsort(-weights, kind="stable")
    if threshold is not None:
        return tuple(int(j) for j in order if weights[j] >= threshold)
    return tuple(int(j) for j in order[:top_k])


def predict(
    model: Model, clips: Sequence[Clip], top_k: int | None = None, threshold: float | None = None
) -> tuple[list[str], np.ndarray, list[tuple[int, ...]]]:
    """Predicted labels, per-clip joint weights (n, 21) (those of the predicted class) and the
    main-joint sets (joint indices, strongest first)."""
    k = model.config.top_k if top_k is None else top_k
    th = model.config.threshold if threshold is None else threshold
    s, _ = scores(model, clips)
    pred = s.argmax(axis=1) if len(clips) else np.zeros(0, np.int64)
    weights = model.joint_weights[pred]
    return [str(model.classes[i]) for i in pred], weights, [main_joint_set(w, k, th) for w in weights]


def main_joints_table(
    clips: Sequence[Clip], labels: Sequence[str], weights: np.ndarray, sets: Sequence[tuple[int, ...]]
) -> pa.Table:
    """Per-clip result rows: seq_id, predicted label, 21 joint weights, main joint indices/names."""
    return pa.table(
        {
            "seq_id": pa.array([c.seq_id for c in clips], pa.string()),
            "predicted": pa.array(list(labels), pa.string()),
            "joint_weights": pa.FixedSizeListArray.from_arrays(
                pa.array(np.asarray(weights, np.float32).reshape(-1), pa.float32()), J
            ),
            "main_joints": pa.array([list(s) for s in sets], pa.list_(pa.int8())),
            "main_joint_names": pa.array([[sk.JOINTS[j] for j in s] for s in sets], pa.list_(pa.string())),
        }
    )
