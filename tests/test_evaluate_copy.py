"""The evaluation a copy cannot pass (issue 33): the matched copy, novelty and variety in metres,
and a verdict that fails for a "generator" that returns its reference plus smooth noise and for
one that ignores its noise, run through the real `evaluate` on a real build."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from animgan.model import evaluate as ev
from animgan.model import novelty as nv
from animgan.model.metrics import interval
from animgan.model.report import TARGETS, earns_its_place
from animgan.pipeline.build import build
from animgan.schemas import manifest as mf


@pytest.fixture(scope="module")
def dataset(sample_corpus, tmp_path_factory):
    out = tmp_path_factory.mktemp("evalcopy") / "out"
    build([sample_corpus / "bvh"], out, progress=False, workers=1)
    return out


class Copier:
    """A 'generator' that returns its reference turned by smooth noise of `scale_m` metres (new
    noise per sample), or, with `fixed`, the same clip for every seed (it ignores its noise)."""

    def __init__(self, vocab: list[str], scale_m: float, fixed: bool = False):
        self.fps, self.vocab, self.scale, self.fixed = 5.0, vocab, scale_m, fixed
        self.cfg = SimpleNamespace(label_field="label", model="stc")

    def sample(self, ref, n: int, seed: int):
        draws = []
        for k in range(n):
            rng = np.random.default_rng(0 if self.fixed else (seed, k))
            draws.append(nv.matched_copy(ref.rotations, ref.root_position, self.scale, self.fps, rng))
        return draws


class Reverser(Copier):
    """A poor C-GAN stand-in: the reference played backwards (same label, far from it)."""

    def sample(self, ref, n: int, seed: int):
        return [(ref.rotations[::-1].astype(np.float64), ref.root_position.astype(np.float64)) for _ in range(n)]


def _run(dataset, tmp_path, stc):
    vocab = sorted({v for v in mf.read_table(dataset, columns=["label"]).column("label").to_pylist() if v})
    return ev.evaluate(
        "copier",
        "reverser",
        dataset,
        tmp_path / "report",
        n_refs=8,
        repeats=4,
        recogniser_epochs=3,
        figures=False,
        samplers={"stc": stc(vocab), "cgan": Reverser(vocab, 0.0)},
    )


def test_the_matched_copy_lies_where_it_is_asked():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 2 * np.pi, 40)
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (40, 21, 1))
    rot[:, 6, 0], rot[:, 6, 3] = np.cos(0.5 * np.sin(t)), np.sin(0.5 * np.sin(t))  # an arm swinging
    root = np.zeros((40, 3)) + [0.0, 0.95, 0.0]
    ref = nv.hip_relative(rot, root)
    for target in (0.01, 0.05, 0.12):
        r, p = nv.matched_copy(rot, root, target, 5.0, rng)
        assert nv.distance(nv.hip_relative(r, p), ref) == pytest.approx(target, rel=1e-3)
        assert np.allclose(np.linalg.norm(r, axis=-1), 1.0) and np.array_equal(p, root)
    parts = nv.part_errors(ref + [0.0, 0.0, 0.1], ref)
    assert all(v == pytest.approx(0.1) for v in parts.values())


def test_a_copy_of_the_reference_does_not_earn_its_place(dataset, tmp_path):
    res = _run(dataset, tmp_path, lambda vocab: Copier(vocab, 0.09))
    s, v = res["summary"], res["verdict"]
    assert s["perturbed"]["d_reference"]["mean"] == pytest.approx(s["stc"]["d_reference"]["mean"], rel=1e-2)
    assert s["stc"]["d_reference"]["mean"] == pytest.approx(0.09, rel=1e-2)
    assert s["real"]["d_reference"]["mean"] == 0.0 and s["stc"]["sample_spread"]["mean"] > 0.05
    # closer than the backwards C-GAN, as real-looking as the copy it is: and still not enough
    assert v["checks"]["closer_than_cgan"] and v["checks"]["fid_vs_copy"]
    assert v["checks"]["better_than_copy"] is False and v["earns_its_place"] is False
    report = (tmp_path / "report" / "report.md").read_text()
    assert "does not earn its place" in report and "NO: better than the matched copy" in report
    assert "hip-relative" in res["distances"] and "all 21 joints" in res["dtw_joints"]  # no main-joint stage ran


def test_a_generator_that_ignores_its_noise_does_not_earn_its_place(dataset, tmp_path):
    res = _run(dataset, tmp_path, lambda vocab: Copier(vocab, 0.09, fixed=True))
    v = res["verdict"]
    assert res["summary"]["stc"]["sample_spread"]["mean"] == 0.0
    assert v["checks"]["variety"] is False and v["earns_its_place"] is False


def test_the_recogniser_is_trained_once_per_data_set_version(dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("ANIMGAN_CACHE", str(tmp_path / "cache"))
    calls = []
    real = ev.rec.train_recogniser

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(ev.rec, "train_recogniser", spy)
    for k in range(2):
        vocab = sorted({v for v in mf.read_table(dataset, columns=["label"]).column("label").to_pylist() if v})
        ev.evaluate(
            "copier", "reverser", dataset, tmp_path / f"report{k}", n_refs=3, repeats=1, recogniser_epochs=2,
            figures=False, samplers={"stc": Copier(vocab, 0.05), "cgan": Reverser(vocab, 0.0)},
        )  # fmt: skip
    assert len(calls) == 1 and (tmp_path / "report1" / "recogniser.pt").is_file()


def _summary(over: dict | None = None) -> dict:
    """A summary that meets every target; `over`: (candidate, metric) -> mean to change."""
    base = {
        "real": dict(fid=10, agreement=1.0, d_reference=0, d_nearest_train=0.05, contact=0.8, jitter=20),
        "stc": dict(
            fid=11, agreement=0.95, d_reference=0.06, d_nearest_train=0.08, sample_spread=0.09, err_hands=0.06,
            err_arms=0.05, err_legs=0.04, contact=0.75, jitter=22, speed_ratio_min=0.9, speed_ratio_max=1.1,
        ),
        "perturbed": dict(fid=20, agreement=0.9),
        "cgan": dict(fid=30, agreement=0.4, d_reference=0.2),
    }  # fmt: skip
    for (name, key), value in (over or {}).items():
        base[name][key] = value
    return {n: {k: interval([v, v]) for k, v in m.items()} for n, m in base.items()}


def test_every_check_can_fail_alone():
    checks, _ = earns_its_place(_summary())
    assert all(checks.values()), checks
    flips = {
        "closer_than_cgan": {("stc", "d_reference"): 0.3},
        "better_than_copy": {("perturbed", "fid"): 11, ("perturbed", "agreement"): 0.95},
        "fid_vs_real": {("stc", "fid"): 16},
        "agreement_vs_real": {("stc", "agreement"): 0.85, ("perturbed", "agreement"): 0.8},
        "variety": {("stc", "sample_spread"): TARGETS["spread_m"] - 0.001},
        "novelty": {("stc", "d_nearest_train"): 0.04},
        "arms": {("stc", "err_hands"): 0.09},
        "contact": {("stc", "contact"): 0.6},
        "jitter": {("stc", "jitter"): 26},
        "speed": {("stc", "speed_ratio_min"): 0.7},
    }
    for name, over in flips.items():
        checks, why = earns_its_place(_summary(over))
        assert not checks[name] and [k for k, ok in checks.items() if not ok] == [name], (name, checks)
        assert why[name]


def test_the_readme_table_is_written_from_results_json(dataset, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    _run(dataset, tmp_path, lambda vocab: Copier(vocab, 0.09))
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n<!-- eval-table -->\nold numbers\n<!-- /eval-table -->\n\nafter\n")
    tool = Path(__file__).resolve().parents[1] / "tools" / "eval_table.py"
    r = subprocess.run(
        [sys.executable, str(tool), str(tmp_path / "report"), "--readme", str(readme)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    text = readme.read_text()
    assert "old numbers" not in text and text.endswith("after\n") and "at commit" in text
    assert "| Distance to reference m |" in text and "NO: better than the matched copy" in text
    assert "does not earn its place" in text
