"""Evaluation of STC-GAN against C-GAN, retrieval, real clips and a noisy baseline.

Feature metrics follow Action2Motion / ACTOR (docs/algorithms.md#generation-metrics) on the penultimate features of
`model.recogniser` (trained on the real train split):  FID (against the real train clips),
Diversity, Multimodality, recogniser agreement.  Kinematic metrics work on world / hip-relative
joint positions from `ops.kinematics.forward_kinematics` at the data set's rate (its manifest's
`fps`, 5 by default).

References come from the test split of the data set the runs were trained on, or, with
`references=OTHER` (`--references`), from the real clips of a separate build: takes the runs
never saw (a clip whose input is also in the training build is left out, by content hash), with
labels matched to the runs' and the recogniser's vocabularies by name (a reference whose label
they lack is left out and counted, never given another label's class).

Candidates, per reference clip of the test split:
* real       - the reference itself (the ceiling; its similarity columns are trivially perfect);
* retrieval  - a random real train clip with the reference's label (real vs real similarity);
* cgan       - C-GAN sample for the reference's label, same length (root over the origin);
* stc        - STC-GAN sample from the reference (root copied from the reference);
* perturbed  - the matched copy: the reference plus a smooth (time-correlated) rotation
               perturbation scaled per reference to lie exactly as far from it as STC-GAN's
               sample does (`model.novelty`): at equal distance, STC-GAN must look as real and
               as recognisable as a copy, or its deviation is error, not variation;
* noisy      - the reference with Gaussian noise added to every quaternion component;
* embedded   - the reference through STC-GAN's pose embedding alone (encoded and decoded, root
               kept): what the generator's condition still holds of the reference, so its
               d_reference and per-part errors are the floor under STC-GAN's (a diagnostic).
Novelty and variety for every candidate, in metres on hip-relative positions (`novelty.ALIGNMENT`):
`d_reference` (to its reference), `d_nearest_train` (to the nearest real train clip; the real
candidate's is the reference's own), `sample_spread` (between two samples of one reference), and
the per-body-part distance to the reference (`err_hands`, `err_arms`, `err_legs`, `err_spine`).
Generation (`model.sampler`) repeats `generate.generate`'s steps (generator, embedding codes, root track,
`generate.finish_clip`: normalised, feet planted unless `--no-foot-cleanup`) in memory instead of
writing BVH files.  Every number is computed for
`repeats` seeds (new samples, retrieval draws, noise, pair draws and a bootstrap of the real
train features for FID) and reported as mean with a 95% interval, mean +- 1.96 std / sqrt(n).
`animgan evaluate`'s options: `animgan.commands.evaluate`.
"""

from __future__ import annotations

import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from animgan.core import skeleton as sk
from animgan.core.files import atomic_write_text
from animgan.core.motion import Clip
from animgan.model import novelty as nv
from animgan.model import recogniser as rec
from animgan.model.metrics import (
    FPS,
    add_rotation_noise,
    bone_length_error,
    diversity,
    dtw,
    fid,
    foot_contact,
    foot_skating,
    interval,
    jitter,
    mean_speed,
    multimodality,
)
from animgan.model.references import (
    choose_references,
    known_label,
    label_of,
    outside_references,
    read_clips,
    retrieve,
    through_embedding,
)
from animgan.model.report import markdown_report, plot_clips, plot_contact_sheet, plot_metrics, verdict
from animgan.model.sampler import Sampler
from animgan.ops import kinematics

log = logging.getLogger(__name__)

CANDIDATES = ("real", "retrieval", "cgan", "stc", "perturbed", "noisy", "embedded")


def _main_joints(shards: Path) -> dict[str, list[int]]:
    from animgan.pipeline.stages import read_main_joints

    t = read_main_joints(Path(shards), columns=["seq_id", "main_joints"])
    if t is None:
        return {}
    return {
        i: [int(j) for j in js]
        for i, js in zip(t.column("seq_id").to_pylist(), t.column("main_joints").to_pylist())
        if js
    }


def cache_dir() -> Path:
    """Where trained recognisers are kept between reports: $ANIMGAN_CACHE, else ~/.cache/animgan."""
    import os

    return Path(os.environ.get("ANIMGAN_CACHE") or Path.home() / ".cache" / "animgan") / "recognisers"


def get_recogniser(
    clips: list[Clip], manifest: dict, path: Path, epochs: int = 60, seed: int = 0, field: str = "label"
):
    """The recogniser of this data set version: `path` (the report's copy) or the cache's when
    either was trained on it with these settings, else trained and saved to both (cached per
    data set version, label field, epochs and seed: a second report does not train it again)."""
    version = rec.dataset_version(manifest)
    cached = cache_dir() / f"{version[:24]}_{field}_e{epochs}_s{seed}.pt"
    for p in (path, cached):
        if p.is_file():
            try:
                model, meta = rec.load(p, dataset=version)
            except ValueError as e:
                log.warning("not using %s: %s", p, e)
                continue
            if meta.get("epochs", epochs) == epochs and meta.get("seed", seed) == seed:
                if p != path:
                    rec.save(path, model, meta)
                return model, meta
    vocab = sorted({known_label(c, field) for c in clips})
    split = {s: [c for c in clips if c.split == s] for s in ("train", "val", "test")}
    seqs = {s: [rec.hip_relative(c.rotations, c.root_position) for c in cs] for s, cs in split.items()}
    ys = {s: np.array([vocab.index(known_label(c, field)) for c in cs]) for s, cs in split.items()}
    model, meta = rec.train_recogniser(
        seqs["train"], ys["train"], vocab, val=(seqs["val"], ys["val"]), epochs=epochs, seed=seed, dataset=version
    )
    meta["test_accuracy"] = rec.accuracy(model, seqs["test"], ys["test"]) if seqs["test"] else None
    meta["train_accuracy"] = rec.accuracy(model, seqs["train"], ys["train"])
    meta.update(epochs=epochs, seed=seed)
    rec.save(path, model, meta)
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        rec.save(cached, model, meta)
    except OSError as e:  # a read-only home: the report's own copy still serves
        log.warning("recogniser not cached (%s): %s", cached, e)
    return model, meta


def _clip_metrics(rot, root, ref_hr, joints, bank: np.ndarray, fps: float = FPS) -> dict:
    pos = kinematics.forward_kinematics(rot, root)
    hr = pos - pos[:, :1]
    ref_speed = mean_speed(ref_hr, fps)
    parts = nv.part_errors(hr, ref_hr)
    return {
        "d_reference": nv.distance(hr, ref_hr),
        "d_nearest_train": nv.nearest_train(hr, bank),
        **{f"err_{k}": v for k, v in parts.items()},
        "speed": mean_speed(hr, fps),
        "speed_ratio": mean_speed(hr, fps) / ref_speed if ref_speed > 0 else float("nan"),
        "dtw": dtw(hr[:, joints], ref_hr[:, joints]),
        "jitter": jitter(pos, fps),
        "skating": foot_skating(pos, fps),
        "contact": foot_contact(pos),
        "bone_error": bone_length_error(pos),
    }


def score_candidates(
    samples: dict[str, list[list[tuple[np.ndarray, np.ndarray]]]],
    refs: list[Clip],
    model,
    vocab: list[str],
    train_feats: np.ndarray,
    main: dict[str, list[int]],
    rng: np.random.Generator,
    field: str = "label",
    fps: float = FPS,
    bank: np.ndarray | None = None,
) -> dict[str, dict[str, float]]:
    """One repeat: samples[candidate][i] = list of (rotations, root) for reference i (first one
    scored; the second, when present, gives the intra-reference spread).  `main`: the joints
    DTW compares per reference (all joints for one it lacks); `bank`: novelty.train_bank of the
    real train clips.  -> metric means."""
    bank = np.zeros((0, nv.RESAMPLED, sk.N_JOINTS, 3)) if bank is None else bank
    ref_seqs = [rec.hip_relative(r.rotations, r.root_position) for r in refs]
    ref_feats, _ = rec.predict(model, ref_seqs)
    ref_pos = [kinematics.forward_kinematics(r.rotations, r.root_position) for r in refs]
    ref_lab = np.array([vocab.index(known_label(r, field)) for r in refs])
    boot = train_feats[rng.integers(0, len(train_feats), len(train_feats))]
    out = {}
    for name, per_ref in samples.items():
        first = [s[0] for s in per_ref]
        feats, pred = rec.predict(model, [rec.hip_relative(r, p) for r, p in first])
        per = [
            _clip_metrics(
                r, p, ref_pos[i] - ref_pos[i][:, :1], main.get(refs[i].seq_id, list(range(sk.N_JOINTS))), bank, fps
            )
            for i, (r, p) in enumerate(first)
        ]
        with warnings.catch_warnings():  # a metric undefined for every clip stays NaN ("n/a")
            warnings.simplefilter("ignore", RuntimeWarning)
            m = {k: float(np.nanmean([d[k] for d in per])) for k in per[0]}
            by_label: dict[str, list[float]] = {}
            for i, d in enumerate(per):
                by_label.setdefault(vocab[ref_lab[i]], []).append(d["speed_ratio"])
            ratios = [float(np.nanmean(v)) for v in by_label.values()]
            m["speed_ratio_min"], m["speed_ratio_max"] = float(np.nanmin(ratios)), float(np.nanmax(ratios))
        m["bone_error"] = float(max(d["bone_error"] for d in per))
        m.update(
            fid=fid(boot, feats),
            diversity=diversity(feats, rng),
            multimodality=multimodality(feats, ref_lab, rng),
            agreement=float(np.mean(pred == ref_lab)),
            feature_distance=float(np.linalg.norm(feats - ref_feats, axis=1).mean()),
        )
        seconds = [s[1] for s in per_ref if len(s) > 1]
        if len(seconds) == len(per_ref):
            f2, _ = rec.predict(model, [rec.hip_relative(r, p) for r, p in seconds])
            m["feature_spread"] = float(np.linalg.norm(feats - f2, axis=1).mean())
            m["sample_spread"] = float(
                np.mean([nv.distance(nv.hip_relative(*a), nv.hip_relative(*b)) for a, b in zip(first, seconds)])
            )
        else:
            m["feature_spread"] = m["sample_spread"] = float("nan")
        out[name] = m
    return out


def sample_seed(seed: int, repeat: int, index: int) -> int:
    """The generator's noise seed for reference `index` in repeat `repeat` of an evaluation."""
    return seed * 100_003 + repeat * 1009 + index


def evaluate(
    run_stc: str | Path,
    run_cgan: str | Path | None,
    shards: str | Path,
    out_dir: str | Path,
    n_refs: int = 50,
    seed: int = 0,
    repeats: int = 10,
    noise_sigma: float = 0.1,
    recogniser_epochs: int = 60,
    figures: bool = True,
    label_field: str | None = None,
    foot_cleanup: bool = True,
    references: str | Path | None = None,
    samplers: dict | None = None,
) -> dict:
    """Score the candidates on up to `n_refs` references (the test split of `shards`, or the
    real clips of the separate build `references`); write REPORT_DIR/report.md, results.json,
    metrics.png, clips.png and recogniser.pt.  Labels (recogniser, agreement, retrieval,
    multimodality) come from `label_field`, by default the one the C-GAN was trained on ("label"
    without a C-GAN run).  `samplers`: {"stc": ..., "cgan": ...} objects with Sampler's
    `sample`, `fps`, `vocab` and `cfg` instead of the runs (tests: a model that copies).
    Returns the results dict."""
    from animgan.schemas import manifest as mf

    torch.set_num_threads(1)

    from animgan.pipeline.outdir import claim_results

    shards, out = mf.snapshot(Path(shards)), Path(out_dir)  # one generation of the build throughout
    claim_results(out, "evaluate")  # never over a folder of someone else's files
    if samplers is None:
        samplers = {"stc": Sampler(run_stc, foot_cleanup)}
        if run_cgan is not None:
            samplers["cgan"] = Sampler(run_cgan, foot_cleanup)
    field = label_field or (samplers["cgan"].cfg.label_field if "cgan" in samplers else "label")
    if "cgan" in samplers and samplers["cgan"].cfg.label_field != field:
        raise ValueError(
            f"{run_cgan}: the C-GAN was trained on {samplers['cgan'].cfg.label_field!r}, not on --label-field {field!r}"
        )
    clips, manifest = read_clips(shards, field)
    if not clips:
        raise ValueError(f"{shards}: no real clip has a {field!r} value to evaluate against")
    fps = mf.rate(manifest)[0]
    for s in samplers.values():
        if s.fps != fps:
            raise ValueError(f"{s.run}: trained at {s.fps:g} fps, {shards} is built at {fps:g} fps")
    name = "recogniser.pt" if field == "label" else f"recogniser_{field}.pt"
    model, meta = get_recogniser(clips, manifest, out / name, epochs=recogniser_epochs, seed=seed, field=field)
    vocab = list(meta["vocab"])
    known = set(vocab).intersection(*(s.vocab for s in samplers.values()))  # labels every model has
    train = [c for c in clips if c.split == "train"]
    if references is None:
        in_split = [c for c in clips if c.split == "test"]
        tests = [c for c in in_split if label_of(c, field) in known]
        ref_from = {
            "build": str(shards),
            "split": "test",
            "left_out": {"label_unknown_to_the_runs": len(in_split) - len(tests)},
        }
        main = _main_joints(shards)
        if not tests:
            raise ValueError(f"{shards}: no test clips to evaluate on")
    else:
        tests, other_m, left_out = outside_references(references, field, manifest, known, fps, train)
        ref_from = {
            "build": str(references),
            "split": "all",
            "dataset_version": rec.dataset_version(other_m),
            "left_out": left_out,
        }
        main = _main_joints(Path(references))
        if not tests:
            raise ValueError(
                f"{references}: no real clip outside the training build with a {field!r} the runs know ({left_out})"
            )
    refs = choose_references(tests, n_refs, seed)
    if all(c.seq_id in main for c in refs):
        dtw_joints = "each reference's main joints (ST-NBNN, the build's main_joints stage)"
    else:  # never called "main joints" when they are not: every joint, for every reference
        missing = sum(c.seq_id not in main for c in refs)
        dtw_joints = f"all {sk.N_JOINTS} joints ({missing} of {len(refs)} references have no main joints in the build)"
        main = {}
    train_feats, _ = rec.predict(model, [rec.hip_relative(c.rotations, c.root_position) for c in train])
    bank = nv.train_bank([(c.rotations, c.root_position) for c in train])
    embedded = through_embedding(getattr(samplers["stc"], "embedder", None), refs)
    per_repeat: list[dict[str, dict[str, float]]] = []
    keep: dict[str, list] | None = None
    for r in range(repeats):
        rng = np.random.default_rng((seed, r))
        samples: dict[str, list] = {
            "real": [[(c.rotations.astype(np.float64), c.root_position.astype(np.float64))] for c in refs]
        }
        samples["retrieval"] = [
            [(d.rotations.astype(np.float64), d.root_position.astype(np.float64))]
            for d in retrieve(refs, train, field, rng)
        ]
        for name, s in samplers.items():
            samples[name] = [s.sample(c, 2, sample_seed(seed, r, i)) for i, c in enumerate(refs)]
        # the matched copy: as far from each reference as STC-GAN's first sample is
        samples["perturbed"] = [
            [
                nv.matched_copy(
                    c.rotations,
                    c.root_position,
                    nv.distance(nv.hip_relative(*samples["stc"][i][0]), nv.hip_relative(c.rotations, c.root_position)),
                    fps,
                    rng,
                )
                for _ in range(2)
            ]
            for i, c in enumerate(refs)
        ]
        samples["noisy"] = [
            [
                (
                    add_rotation_noise(c.rotations.astype(np.float64), noise_sigma, rng),
                    c.root_position.astype(np.float64),
                )
                for _ in range(2)
            ]
            for c in refs
        ]
        if embedded:
            samples["embedded"] = embedded
        per_repeat.append(score_candidates(samples, refs, model, vocab, train_feats, main, rng, field, fps, bank))
        keep = keep or samples
    if keep is None:  # no repeat ran
        raise ValueError(f"repeats must be at least 1, not {repeats}")
    names = [n for n in CANDIDATES if n in per_repeat[0]]
    keys = list(per_repeat[0]["real"])
    summary = {n: {k: interval([p[n][k] for p in per_repeat]) for k in keys} for n in names}
    results = {
        "shards": str(shards),
        "dataset_version": rec.dataset_version(manifest),
        "run_stc": str(run_stc),
        "run_cgan": None if run_cgan is None else str(run_cgan),
        "n_refs": len(refs),
        "repeats": repeats,
        "seed": seed,
        "noise_sigma": noise_sigma,
        "label_field": field,
        "foot_cleanup": foot_cleanup,
        "fps": fps,
        "references": [c.seq_id for c in refs],
        "references_from": ref_from,
        "distances": nv.ALIGNMENT,
        "dtw_joints": dtw_joints,
        "recogniser": {k: v for k, v in meta.items() if k != "vocab"} | {"vocab": vocab},
        "summary": summary,
        "verdict": verdict(summary),
        "per_repeat": per_repeat,
    }
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, allow_nan=True))
    if figures:
        plot_metrics(summary, out / "metrics.png")
        labels = [label_of(c, field) for c in refs]
        show = [labels.index(lab) for lab in dict.fromkeys(labels)][:4]  # different labels
        plot_clips([refs[i] for i in show], {n: [keep[n][i] for i in show] for n in names}, out / "clips.png")
        sheet = [refs[i] for i in [labels.index(lab) for lab in dict.fromkeys(labels)][:5]]  # 5 labels
        cols: dict[str, list] = {}
        for name, s in samplers.items():
            draws = [s.sample(c, 3 if name == "stc" else 1, sample_seed(seed, 0, k)) for k, c in enumerate(sheet)]
            for k in range(len(draws[0])):
                cols[f"{name} {k + 1}" if len(draws[0]) > 1 else name] = [d[k] for d in draws]
        plot_contact_sheet(sheet, cols, out / "contact_sheet.png")
    atomic_write_text(out / "report.md", markdown_report(results, figures))
    return results
