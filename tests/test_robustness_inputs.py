"""Bad inputs made from good files (tests/robustness_corpus.py): every one is refused with an
AdapterError naming the file (or read, when the damage leaves a valid file), in bounded time and
memory; the build finishes with every good file's clips; nothing executes or expands data."""

from __future__ import annotations

import json
import re
import sys
import time
import tracemalloc
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import robustness_corpus as rc  # noqa: E402

from animgan.adapters.base import AdapterError, adapters  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> dict[str, list[Path]]:
    return rc.write_small_corpus(tmp_path_factory.mktemp("robust_good"), seconds=2.0, per_format=1)


@pytest.fixture(scope="module")
def checked(small, tmp_path_factory):
    """Every bad input of every kind, classified in the sandboxed checker (one child process)."""
    pairs = rc.materialise(rc.all_bad_inputs(small, seed=0, n_trunc=8), tmp_path_factory.mktemp("robust_bad"))
    return pairs, rc.check_files([p for _, p in pairs])


def test_corpus_covers_every_format_and_kind(small, checked):
    pairs, _ = checked
    from animgan.adapters import adapters

    assert set(adapters()) - {"video", "openpose"} <= set(small)  # every writer-backed adapter
    kinds = {b.kind for b, _ in pairs}
    for k in (
        "truncated",
        "empty",
        "garbage",
        "utf-16",
        "latin-1-bytes",
        "value-nan",
        "value-inf",
        "frames-huge",
        "frame-time-zero",
        "frame-time-negative",
        "channels-count-wrong",
        "cycle-joint-reuses-root-name",
        "duplicate-names",
        "brace-unbalanced-open",
        "xml-billion-laughs",
        "xml-external-file",
        "xml-external-http",
        "csv-ragged-short",
        "ntu-frames-huge",
        "ntu-joints-wrong",
        "npy-frames-huge",
        "npy-pickled",
        "npz-member-pickled",
        "npz-member-frames-huge",
        "npz-member-damaged",
    ):
        assert k in kinds, k
    assert len(pairs) > 300


def test_every_bad_input_refused_cleanly(checked):
    """No crash (another exception type, in the adapter or the pipeline after it), no hang."""
    pairs, results = checked
    bad = [
        (b.kind, p.name, r["outcome"], r.get("stage"), r.get("error"))
        for (b, p), r in zip(pairs, results)
        if r["outcome"] not in ("refused", "ok", "no-adapter")
    ]
    assert not bad, bad[:10]


def test_refusals_name_the_file_and_a_reason(checked):
    pairs, results = checked
    for (_b, p), r in zip(pairs, results):
        if r["outcome"] == "refused" and not r["error"].startswith(("pipeline:", "validation:")):
            assert str(p) in r["error"] and len(r["error"]) > len(str(p)) + 5, r


def test_memory_stays_small(checked):
    """No bad input makes a parser allocate far beyond the file (headers are checked first)."""
    pairs, results = checked
    worst = max(results, key=lambda r: r.get("peak_mb", 0))
    assert worst["peak_mb"] < 300, worst


def test_specific_refusals(checked):
    pairs, results = checked
    by_kind: dict[str, list[dict]] = {}
    for (b, _), r in zip(pairs, results):
        by_kind.setdefault(b.kind, []).append(r)
    for kind in (
        "frames-huge",
        "frames-zero",
        "frames-negative",
        "frame-time-zero",
        "frame-time-negative",
        "frame-time-huge",
        "frame-time-nan",
        "cycle-joint-reuses-root-name",
        "duplicate-names",
        "brace-unbalanced-open",
        "brace-unbalanced-close",
        "root-twice-nested",
        "xml-billion-laughs",
        "xml-external-file",
        "xml-external-http",
        "xml-external-dtd",
        "xml-parameter-entity",
        "ntu-frames-huge",
        "ntu-joints-huge",
        "empty",
        "garbage",
        "nul-bytes",
        "utf-16",
    ):
        rs = by_kind.get(kind, [])
        assert rs, kind
        assert all(r["outcome"] in ("refused", "no-adapter") for r in rs), (kind, rs)


def test_huge_header_refused_before_allocating(tmp_path, small):
    """A BVH claiming 10^12 frames, an NTU file claiming 10^12 frames: refused with a small peak."""
    from animgan.adapters import bvh, ntu

    t = small["bvh"][0].read_text()
    p = tmp_path / "huge.bvh"
    p.write_text(re.sub(r"^Frames:.*$", "Frames: 1000000000000", t, count=1, flags=re.M))
    q = tmp_path / "huge.skeleton"
    lines = small["ntu"][0].read_text().split("\n", 1)
    q.write_text("1000000000000\n" + lines[1])
    for path, reader in ((p, bvh.read), (q, ntu.read)):
        tracemalloc.start()
        with pytest.raises(AdapterError) as e:
            reader(path)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert str(path) in str(e.value)
        assert peak < 8 * path.stat().st_size + 16 * 2**20, peak


# ------------------------------------------------------------------------------ XML
def test_billion_laughs_and_external_entities_refused_by_both_guards(tmp_path):
    from animgan.adapters import mmm

    cases = {
        "laughs": rc.BILLION_LAUGHS,
        "file": b'<?xml version="1.0"?><!DOCTYPE MMM [<!ENTITY x SYSTEM "file:///etc/passwd">]><MMM>&x;</MMM>',
        "http": b'<?xml version="1.0"?><!DOCTYPE MMM [<!ENTITY x SYSTEM "http://127.0.0.1:9/">]><MMM>&x;</MMM>',
    }
    for name, data in cases.items():
        for scan in (True, False):  # the byte scan, and defusedxml alone
            t0 = time.monotonic()
            with rc.alarm(10), pytest.raises(AdapterError) as e:
                mmm.parse_xml_bytes(data, f"{name}.xml", scan=scan)
            assert "refused" in str(e.value) and time.monotonic() - t0 < 5
        p = tmp_path / f"{name}_mmm.xml"
        p.write_bytes(data)
        with pytest.raises(AdapterError) as e:
            list(adapters()["mmm"].read(p))
        assert str(p) in str(e.value) and "root:" not in str(e.value)  # /etc/passwd never read into it


# ------------------------------------------------------------------------------ paths
@pytest.mark.parametrize("joints", ["../../../../etc/passwd", "/etc/passwd", "sub/../../outside.json"])
def test_joint_csv_mapping_path_escape_refused(small, tmp_path, joints):
    src = small["joint_csv"][0]
    (tmp_path / "outside.json").write_text(json.dumps({"Hips": "pelvis"}))
    folder = tmp_path / "data"
    folder.mkdir()
    ((b, p),) = rc.materialise([rc.Bad("escape", str(src), src.read_bytes(), rc.suffix_of(src))], folder)
    mp = p.with_suffix(".mapping.json")
    m = json.loads(mp.read_text())
    m["joints"] = joints
    mp.write_text(json.dumps(m))
    with pytest.raises(AdapterError) as e:
        list(adapters()["joint_csv"].read(p))
    assert "outside" in str(e.value) and str(p) in str(e.value)


# ------------------------------------------------------------------------------ build
def test_build_finishes_with_every_good_files_clips(small, checked, tmp_path):
    """Good files mixed with one bad file of every kind: the build reports each bad one and keeps
    exactly the clips a build of the good files alone makes."""
    from animgan.pipeline.build import build
    from animgan.schemas import manifest as mf

    pairs, results = checked
    good_dir = next(iter(small.values()))[0].parent.parent
    ref = build([good_dir], tmp_path / "ref", workers=1, progress=False)
    seen, picks = set(), []
    for (b, p), r in zip(pairs, results):
        if b.kind not in seen and r["outcome"] == "refused":
            seen.add(b.kind)
            picks.append(p)
    mixed = tmp_path / "mixed"
    import shutil

    shutil.copytree(good_dir, mixed / "good")
    for p in picks:
        for f in p.parent.glob(p.name.split("_")[0] + "_*"):
            shutil.copyfile(f, (mixed / "bad").mkdir(exist_ok=True, parents=True) or mixed / "bad" / f.name)
    m = build([mixed], tmp_path / "out", workers=2, progress=False)
    assert m["totals"]["clips"] == ref["totals"]["clips"] > 0
    assert m["totals"]["failed"] >= len(picks) * 0.9
    failed = {i["path"]: i["error"] for i in m["inputs"] if i["status"] == "failed"}
    for path, err in failed.items():
        assert path in err and "internal error" not in err, err
    a = mf.read_table(tmp_path / "ref").sort_by("seq_id").column("seq_id")
    b = mf.read_table(tmp_path / "out").sort_by("seq_id").column("seq_id")
    assert a.equals(b)


# ------------------------------------------------------------------------------ other files
def test_video_that_does_not_decode(tmp_path):
    try:
        ad = adapters()["video"]
    except KeyError:
        pytest.skip("video adapter not importable")
    for name, data in (("garbage.mp4", bytes(range(256)) * 64), ("empty.mp4", b""), ("text.mov", b"hello\n" * 100)):
        p = tmp_path / name
        p.write_bytes(data)
        with rc.alarm(60), pytest.raises(AdapterError) as e:
            list(ad.read(p))
        assert str(p) in str(e.value)


def test_model_file_that_is_not_a_model(tmp_path):
    pytest.importorskip("onnxruntime")
    from animgan.pipeline.embedding import Embedder

    for name, data in (("garbage.onnx", bytes(range(256)) * 16), ("empty.onnx", b""), ("json.onnx", b"{}")):
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(ValueError) as e:
            Embedder(p)
        assert str(p) in str(e.value) and "not a usable" in str(e.value)


# ------------------------------------------------------------------------------ nothing executes data
# Patterns that execute or unpickle what they read.  Exceptions must be listed here with a reason.
DANGEROUS = {
    r"\bpickle\.loads?\(": "unpickling runs code",
    r"\bcPickle\b|\bdill\.load|\bjoblib\.load\(": "unpickling runs code",
    r"allow_pickle\s*=\s*True": "np.load with pickles runs code",
    r"(?<![\w.])eval\(": "eval",
    r"(?<![\w.])exec\(": "exec",
    r"\byaml\.load\((?![^)]*SafeLoader)": "yaml.load without SafeLoader",
    r"\byaml\.unsafe_load\(": "yaml.unsafe_load",
    r"\btorch\.load\((?![^)]*weights_only\s*=\s*True)": "torch.load without weights_only=True",
    r"\bshell\s*=\s*True": "a shell command line",
    r"\bos\.system\(": "a shell command line",
    r"\bxml\.dom\.minidom\.parse|\blxml\.etree\.(parse|fromstring)\(": "XML without defusedxml",
    r"\bET\.(parse|fromstring|iterparse|XMLParser)\(": "stdlib XML without defusedxml",
}
ALLOWED = {
    # (file, pattern): why it is safe
    (
        "formats/mmm_xml.py",
        r"\bET\.(parse|fromstring|iterparse|XMLParser)\(",
    ): "the plain-ElementTree branch only runs after the DTD/entity byte scan and when defusedxml is absent",
}


def test_no_code_executes_data():
    files = [
        p
        for d in ("adapters", "core", "formats", "ops", "pipeline", "schemas", "animgan", "model", "benchmarks")
        for p in (REPO / d).rglob("*.py")
        if (REPO / d).is_dir()
    ]
    assert len(files) > 20
    hits = []
    for f in files:
        rel = str(f.relative_to(REPO))
        text = f.read_text(errors="replace")
        code = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
        for pat, why in DANGEROUS.items():
            if (rel, pat) in ALLOWED:
                continue
            for m in re.finditer(pat, code):
                line = code[: m.start()].count("\n") + 1
                hits.append(f"{rel}:{line}: {why}: {code.splitlines()[line - 1].strip()[:100]}")
    assert not hits, "\n".join(hits)


def test_the_scan_catches_what_it_looks_for():
    samples = [
        "x = pickle.loads(b)",
        "np.load(p, allow_pickle=True)",
        "eval(s)",
        "yaml.load(f)",
        "torch.load(p)",
        "subprocess.run(c, shell=True)",
        "ET.fromstring(data)",
    ]
    for s in samples:
        assert any(re.search(p, s) for p in DANGEROUS), s
    for s in [
        "torch.load(p, weights_only=True)",
        "yaml.load(f, Loader=yaml.SafeLoader)",
        "model.eval()",
        "_defused_et.fromstring(data)",
    ]:
        assert not any(re.search(p, s) for p in DANGEROUS), s


# ------------------------------------------------------------------------------ real files
@pytest.mark.slow
def test_bad_inputs_from_real_files(shared_data, tmp_path):
    """The same damage to the smallest real file of each format in the shared data."""
    found = rc.good_files(shared_data)
    picks = {k: [min(v, key=lambda f: f.stat().st_size)] for k, v in found.items() if not k.startswith("video")}
    assert picks
    pairs = rc.materialise(rc.all_bad_inputs(picks, seed=1, n_trunc=4), tmp_path)
    results = rc.check_files([p for _, p in pairs])
    bad = [
        (b.kind, b.source, r["outcome"], r.get("error"))
        for (b, _), r in zip(pairs, results)
        if r["outcome"] not in ("refused", "ok", "no-adapter")
    ]
    assert not bad, bad[:10]
    assert sum(r["outcome"] == "refused" for r in results) > len(results) // 2
