"""`animgan study create`: a study's clips made once and frozen in its folder.

The references, the retrieved clips and the generated ones come from the evaluation's own
machinery (`model.evaluate`: read_clips, choose_references, retrieve, sample_seed; the generators
through `model.sampler.Sampler`), so with the same seed a study rates the references of
`animgan evaluate --seed S` and the clips of its first repeat: a retrieved real train clip with the
reference's label (cut to the reference's length when longer, so both loop together), the C-GAN's
first sample for that label and STC-GAN's first sample from that reference.  Every clip is written
as the player's payload under a random id (clips/<id>.json, titles "reference" / "motion to rate"
only) beside study.json; the folder is built under a temporary name and renamed into place, and an
existing folder is never overwritten."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from animgan.core.files import atomic_write_json, atomic_write_text, fsync_dir, sha256_file
from animgan.model import evaluate as ev
from animgan.model.checkpoint import LAST
from animgan.model.sampler import Sampler
from animgan.web import clips as payloads
from animgan.web.study import design


class StudyExists(FileExistsError):
    """The study folder is there already: studies are never overwritten."""


def _new_id(taken: set[str]) -> str:
    while True:
        i = secrets.token_hex(8)
        if i not in taken:
            taken.add(i)
            return i


def _payload(rotations: np.ndarray, root: np.ndarray, fps: float, title: str) -> str:
    return json.dumps(payloads.payload(rotations, root, fps, title), separators=(",", ":"))


def _check_runs(stc: Sampler, cgan: Sampler, fps: float, shards: Path) -> None:
    for s, want in ((stc, "stc"), (cgan, "cgan")):
        if s.cfg.model != want:
            raise ValueError(f"{s.run}: a {s.cfg.model} run, not the {want} run this option names")
        if s.fps != fps:
            raise ValueError(f"{s.run}: trained at {s.fps:g} fps, {shards} is built at {fps:g} fps")


def create_study(
    run_stc: str | Path,
    run_cgan: str | Path,
    shards: str | Path,
    out: str | Path,
    n_refs: int = 50,
    seed: int = 0,
    foot_cleanup: bool = True,
) -> design.Study:
    """Make the study in `out` (which must not exist) and return it."""
    from animgan.model.recogniser import dataset_version
    from animgan.schemas import manifest as mf

    out, shards = Path(out), Path(shards)
    if out.exists() or out.is_symlink():
        raise StudyExists(f"{out} exists: a study is never overwritten (name a new folder)")
    if n_refs < 1 or seed < 0:
        raise ValueError(f"-n must be at least 1 and --seed at least 0 (got {n_refs}, {seed})")
    stc, cgan = Sampler(run_stc, foot_cleanup), Sampler(run_cgan, foot_cleanup)
    field = cgan.cfg.label_field  # the column the C-GAN is conditioned on names "the same label"
    clips, manifest = ev.read_clips(shards, field)
    fps = mf.rate(manifest)[0]
    _check_runs(stc, cgan, fps, shards)
    known = set(stc.vocab) & set(cgan.vocab)
    tests = [c for c in clips if c.split == "test" and ev.label_of(c, field) in known]
    if not tests:
        raise ValueError(f"{shards}: no test clip with a {field} both runs were trained on")
    refs = ev.choose_references(tests, n_refs, seed)
    train = [c for c in clips if c.split == "train"]
    retrieved = ev.retrieve(refs, train, field, np.random.default_rng((seed, 0)))  # evaluate's repeat 0

    taken: set[str] = set()
    files: dict[str, str] = {}
    references = []
    for i, (ref, got) in enumerate(zip(refs, retrieved)):
        ref_id = _new_id(taken)
        files[ref_id] = _payload(ref.rotations, ref.root_position, fps, "reference")
        t = ref.n_frames
        cands = []
        rid = _new_id(taken)
        files[rid] = _payload(got.rotations[:t], got.root_position[:t], fps, "motion to rate")
        cands.append(design.Candidate(rid, "retrieval", source=got.seq_id))
        for method, sampler in (("cgan", cgan), ("stc", stc)):
            s = ev.sample_seed(seed, 0, i)
            rot, root = sampler.sample(ref, 1, s)[0]
            cid = _new_id(taken)
            files[cid] = _payload(rot, root, fps, "motion to rate")
            cands.append(design.Candidate(cid, method, seed=s))
        by_method = {c.method: c for c in cands}
        label = str(ev.label_of(ref, field))
        references.append(design.Reference(ref.seq_id, label, ref_id, tuple(by_method[m] for m in design.METHODS)))

    settings = {
        "run_stc": str(Path(run_stc).resolve()),
        "run_cgan": str(Path(run_cgan).resolve()),
        "checkpoints_sha256": {m: sha256_file(Path(s.run) / LAST) for m, s in (("stc", stc), ("cgan", cgan))},
        "shards": str(shards.resolve()),
        "dataset_version": dataset_version(manifest),
        "label_field": field,
        "fps": fps,
        "n_refs_asked": n_refs,
        "n_refs": len(references),
        "test_clips": len(tests),
        "foot_cleanup": foot_cleanup,
        "question": design.QUESTION,
        "scale": [v for v, _ in design.SCALE],
    }
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    study = design.Study(seed, tuple(references), settings, created)
    freeze(out, design.to_json(study), files)
    return study


def freeze(out: Path, doc: dict, files: dict[str, str]) -> None:
    """Write study.json and clips/<id>.json into a temporary folder beside `out`, then rename it
    to `out`: a study folder is complete or absent, and an existing one is left alone."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".creating", dir=out.parent))
    try:
        (tmp / design.CLIPS_DIR).mkdir()
        for cid, text in files.items():
            atomic_write_text(tmp / design.CLIPS_DIR / f"{cid}.json", text)
        atomic_write_json(tmp / design.STUDY_FILE, doc)
        fsync_dir(tmp / design.CLIPS_DIR)
        if out.exists() or out.is_symlink():  # made while we generated: keep it, drop ours
            raise StudyExists(f"{out} exists: a study is never overwritten (name a new folder)")
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(out.parent)
