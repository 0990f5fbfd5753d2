"""Main-joint detection with ST-NBNN (Weng, Weng & Yuan, CVPR 2017), as the STC-GAN paper asks.

Follows docs/algorithms.md#st-nbnn and the authors' demo (`calx-git/ST-NBNN-demo`: `NBNN/nbnn.cpp`,
`ST-NBNN/stm_train.m`, `learn_weight.m`, `learn_weightT.m`, `get_xv.m`, `get_ux.m`):

1. Per frame, hips-relative joint positions (FK of the canonical clip minus joint 0).
2. Snippet = L = 10 consecutive frames; part A = positions (L*J*3) L2-normalised, part B = first
   differences p[t+1] - p[t] over the clip (0 at the clip's last frame) L2-normalised separately.
3. N = 15 temporal stages: snippets starting at floor(k (F - L) / (N - 1)), k = 0..N-1.
4. Class references = every stride-1 snippet of the class's training clips; when a training clip's
   own matrix is built its take is left out of the references (leave-one-take-out).
5. Exact 1-NN per stage and class; X_c[d, s] = per-dimension squared difference (D x N).  NBNN
   (no training) = argmin_c sum X_c.
6. One-vs-rest bilinear classifier per class, score_c = u_c^T (m - X_c) v_c + b_c, one alternation
   (demo: one round): v = 1 -> linear SVM for u (liblinear `-s 2`, C = 1, positive weight 10;
   scikit-learn's LinearSVC(dual=False) is that same liblinear primal solver) -> v from the
   squared-hinge QP with v >= 0, sum v = N (scipy SLSQP instead of CVX).
7. Joint weights of class c (the sources leave the aggregation open:
   docs/algorithms.md#st-nbnn-unverified; see `joint_importance`): how much each joint's
   distance-dependent share of the learned score separates the class's training clips from the
   others', clipped at 0, normalised to sum 1.

Choices where the sources are silent (each documented where made): clips shorter than L frames are
padded by holding their last frame (nbnn.cpp's `virNumFrame` padding); the demo's liblinear runs
without a bias term, so LinearSVC runs with fit_intercept=False; the Hips joint is the origin of the
descriptor, so its dimensions are identically zero and it gets weight 0.

Main joints of a clip = the top-k (or above-threshold) joints of its predicted class's weights.
`evaluate` (train split -> val/test accuracy) and `cross_validate` (take-grouped K-fold) compare
ST-NBNN with NBNN and a 1-NN baseline;
`python -m animgan.pipeline.main_joints --shards OUT --label-field label|style [--cv 5]
[--model M.npz --out MJ.parquet]` runs them and stores per-clip main joints.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
from scipy.optimize import minimize
from sklearn.neighbors import KNeighborsClassifier, NearestNeighbors
from sklearn.svm import LinearSVC

from animgan.core import skeleton as sk
from animgan.core.motion import Clip
from animgan.ops.kinematics import forward_kinematics

J = sk.N_JOINTS
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Config:
    snippet_len: int = 10  # L (nbnn.cpp RANGE_ACTION_SNIPPET)
    n_stages: int = 15  # N (nbnn.cpp NUM_STAGES)
    penalty: float = 1.0  # liblinear -c and the QP's C (demo.m `penalty`)
    lam: float = 1.0  # the QP's L (demo.m `Lamdas`)
    pos_weight: float = 10.0  # weight of the positive class (demo.m `weight`)
    rounds: int = 1  # u/v alternations (stm_train.m T = 1)
    top_k: int = 5  # main joints per clip
    threshold: float | None = None  # if set: main joints = normalised weight >= threshold
    svm_tol: float = 1e-4
    svm_max_iter: int = 5000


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
        with open(path, "wb") as fh:  # a file handle: np.savez would append ".npz" to a bare name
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


# ----------------------------------------------------------------------------------------- descriptors


def hips_relative_positions(clip: Clip) -> np.ndarray:
    """(T, 21, 3) joint positions from forward kinematics, minus the hips of the same frame
    (docs/algorithms.md#st-nbnn-steps, step 1).  The clip is already facing +Z at frame 0."""
    p = forward_kinematics(clip.rotations, clip.root_position)
    return p - p[:, :1]


def pad_frames(p: np.ndarray, length: int) -> np.ndarray:
    """Hold the last frame until there are at least `length` frames (nbnn.cpp's virNumFrame padding;
    the demo never needed it, our 5 fps clips can be 2 frames long)."""
    if len(p) >= length:
        return p
    return np.concatenate([p, np.repeat(p[-1:], length - len(p), axis=0)])


def _normalise_rows(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return np.divide(a, n, out=np.zeros_like(a), where=n > 0)  # nbnn.cpp: leave an all-zero part as is


def snippets(p: np.ndarray, snippet_len: int, starts: np.ndarray | None = None) -> np.ndarray:
    """Snippet descriptors (n, 2 * L * J * 3) of hips-relative positions `p` (F, J, 3): the L
    frames' positions, L2-normalised, then their first differences, L2-normalised.  `starts` = first
    frames (default: every stride-1 start)."""
    p = pad_frames(np.asarray(p, dtype=np.float64), snippet_len)
    flat = p.reshape(len(p), -1)
    vel = np.zeros_like(flat)
    vel[:-1] = flat[1:] - flat[:-1]  # nbnn.cpp: 0 for the last frame of the clip
    win_p = np.lib.stride_tricks.sliding_window_view(flat, snippet_len, axis=0)  # (F-L+1, J*3, L)
    win_v = np.lib.stride_tricks.sliding_window_view(vel, snippet_len, axis=0)
    if starts is not None:
        win_p, win_v = win_p[starts], win_v[starts]
    # frame-major, then joint, then xyz: the demo's layout
    a = win_p.transpose(0, 2, 1).reshape(len(win_p), -1)
    b = win_v.transpose(0, 2, 1).reshape(len(win_v), -1)
    return np.concatenate([_normalise_rows(a), _normalise_rows(b)], axis=1).astype(np.float32)


def stage_starts(n_frames: int, snippet_len: int, n_stages: int) -> np.ndarray:
    """First frames of the N temporal stages: floor(k (F - L) / (N - 1)) (docs/algorithms.md#st-nbnn-steps, step 3)."""
    span = max(n_frames, snippet_len) - snippet_len
    k = np.arange(n_stages)
    return np.floor(k * span / max(n_stages - 1, 1)).astype(np.int64)


def stage_snippets(positions: Sequence[np.ndarray], cfg: Config) -> np.ndarray:
    """(n_clips, N, D) stage descriptors."""
    return np.stack(
        [snippets(p, cfg.snippet_len, stage_starts(len(p), cfg.snippet_len, cfg.n_stages)) for p in positions]
    )


def joint_of_dim(snippet_len: int) -> np.ndarray:
    """Joint index of every descriptor dimension (D,)."""
    one_part = np.tile(np.repeat(np.arange(J), 3), snippet_len)
    return np.concatenate([one_part, one_part])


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


# ----------------------------------------------------------------------------------------- evaluation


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


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m animgan.pipeline.main_joints",
        description="ST-NBNN main-joint detection: train on the train split, "
        "report accuracy, optionally save the model and per-clip main joints",
    )
    ap.add_argument("--shards", required=True, help="data set folder written by `animgan build`")
    ap.add_argument("--label-field", default="label", choices=["label", "style"])
    ap.add_argument("--eval-splits", default="val", help="comma-separated, e.g. val or val,test")
    ap.add_argument("--snippet-len", type=int, default=Config.snippet_len)
    ap.add_argument("--stages", type=int, default=Config.n_stages)
    ap.add_argument("--top-k", type=int, default=Config.top_k)
    ap.add_argument(
        "--cv",
        type=int,
        default=0,
        metavar="K",
        help="also report take-grouped K-fold cross-validation over all labelled clips",
    )
    ap.add_argument("--model", help="also fit on the train split and save the model here (.npz)")
    ap.add_argument("--out", help="write per-clip main joints of every clip here (.parquet); needs --model")
    a = ap.parse_args(argv)
    cfg = Config(snippet_len=a.snippet_len, n_stages=a.stages, top_k=a.top_k)
    clips = load_clips(a.shards)
    print(json.dumps(evaluate(clips, a.label_field, cfg, tuple(a.eval_splits.split(","))), indent=1))
    if a.cv:
        print(json.dumps(cross_validate(clips, a.label_field, cfg, a.cv), indent=1))
    if a.model:
        train, labels, _ = training_set(clips, a.label_field)
        model = fit(train, labels, cfg, groups=[take_key(c) for c in train])
        model.save(a.model)
        if a.out:
            import pyarrow.parquet as pq

            labels, w, sets = predict(model, clips)
            pq.write_table(main_joints_table(clips, labels, w, sets), a.out)
    elif a.out:
        print("--out needs --model", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
