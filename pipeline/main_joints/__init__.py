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
`animgan main-joints --shards OUT --label-field label|style [--cv 5] [--model M.npz --out MJ.parquet]`
(`command`) runs them and stores per-clip main joints.

Modules: `descriptors` (steps 1-3 and `Config`), `model` (steps 4-7: distances, `fit`, `predict`,
the `Model` file), `evaluation` (the baselines, `evaluate`, `cross_validate`), `command` (the CLI).
"""

from animgan.pipeline.main_joints.descriptors import (
    Config,
    J,
    hips_relative_positions,
    joint_of_dim,
    pad_frames,
    snippets,
    stage_snippets,
    stage_starts,
)
from animgan.pipeline.main_joints.evaluation import (
    cross_validate,
    evaluate,
    load_clips,
    one_nn_baseline,
    resampled_descriptor,
    take_key,
    training_set,
)
from animgan.pipeline.main_joints.model import (
    FORMAT_VERSION,
    Model,
    fit,
    joint_contributions,
    joint_importance,
    main_joint_set,
    main_joints_table,
    predict,
    sample_means,
    scores,
    stage_distances,
    stage_matrix,
    stage_neighbours,
)

__all__ = [
    "FORMAT_VERSION",
    "J",
    "Config",
    "Model",
    "cross_validate",
    "evaluate",
    "fit",
    "hips_relative_positions",
    "joint_contributions",
    "joint_importance",
    "joint_of_dim",
    "load_clips",
    "main_joint_set",
    "main_joints_table",
    "one_nn_baseline",
    "pad_frames",
    "predict",
    "resampled_descriptor",
    "sample_means",
    "scores",
    "snippets",
    "stage_distances",
    "stage_matrix",
    "stage_neighbours",
    "stage_snippets",
    "stage_starts",
    "take_key",
    "training_set",
]
