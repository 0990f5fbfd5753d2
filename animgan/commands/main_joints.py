"""`animgan main-joints`: ST-NBNN on a built data set: accuracy against NBNN and 1-NN, optionally the
fitted model and every clip's main joints."""

from __future__ import annotations

import argparse
import json

from animgan.commands import UsageError
from animgan.core.files import atomic_path
from animgan.pipeline.main_joints.descriptors import Config
from animgan.pipeline.main_joints.evaluation import cross_validate, evaluate, load_clips, take_key, training_set
from animgan.pipeline.main_joints.model import fit, main_joints_table, predict


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--shards", required=True, help="data set folder written by `animgan build`")
    p.add_argument("--label-field", default="label", choices=["label", "style"])
    p.add_argument("--eval-splits", default="val", help="comma-separated, e.g. val or val,test")
    p.add_argument("--snippet-len", type=int, default=Config.snippet_len)
    p.add_argument("--stages", type=int, default=Config.n_stages)
    p.add_argument("--top-k", type=int, default=Config.top_k)
    p.add_argument(
        "--cv",
        type=int,
        default=0,
        metavar="K",
        help="also report take-grouped K-fold cross-validation over all labelled clips",
    )
    p.add_argument("--model", help="also fit on the train split and save the model here (.npz)")
    p.add_argument("--out", help="write per-clip main joints of every clip here (.parquet); needs --model")


def run(a: argparse.Namespace) -> int:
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
            with atomic_path(a.out) as tmp:
                pq.write_table(main_joints_table(clips, labels, w, sets), tmp)
    elif a.out:
        raise UsageError("main-joints: --out needs --model")
    return 0
