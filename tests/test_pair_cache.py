"""The near-duplicate check's answers kept between builds (pipeline.pair_cache): a rebuild checks
only the pairs it has not checked, and gives what a build with nothing kept gives; a damaged
file, or answers of another check, are not used."""

import json
import shutil

import pytest

from animgan.pipeline import duplicates, pair_cache, pair_check
from animgan.pipeline.build import build
from animgan.pipeline.parts import PARTS
from animgan.schemas import manifest as mf


@pytest.fixture
def checked(monkeypatch) -> list[int]:
    """The number of pairs each frame-by-frame check was given."""
    sizes: list[int] = []
    real = duplicates.check_all

    def spy(todo, load):
        sizes.append(len(todo))
        return real(todo, load)

    monkeypatch.setattr(duplicates, "check_all", spy)
    return sizes


def _outcome(out):
    report = json.loads((mf.snapshot(out) / mf.REPORT).read_text())
    manifest = json.loads((mf.snapshot(out) / mf.MANIFEST).read_text())
    return report["near_duplicates"], [s["sha256"] for s in manifest["shards"]], manifest["split"]


def _corpus(sample_corpus, to):
    for name in ("bvh", "joint_csv", "ntu"):  # each motion in three formats: near-duplicates across them
        shutil.copytree(sample_corpus / name, to / name)
    return to


def test_a_rebuild_checks_only_the_pairs_it_has_not_checked(sample_corpus, tmp_path, checked):
    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0)
    first = _outcome(out)
    assert len(first[0]) >= 5 and (out / PARTS / pair_cache.NAME).is_file()
    every = sum(checked)
    assert every > 20

    checked.clear()
    build([src], out, progress=False, workers=0)
    assert sum(checked) == 0 and _outcome(out) == first  # nothing new: nothing checked

    # one input's frames change: only the pairs with its clips are checked again, and the build
    # gives what a build with nothing kept gives
    bvh = src / "bvh" / "jump_tired_02.bvh"  # a near-duplicate of joint_csv's jump_tired_02
    head, motion = bvh.read_text().split("Frame Time:")
    rows = motion.splitlines()
    for i in range(1, len(rows)):  # every frame: the first rotation channel a little on
        v = rows[i].split()
        rows[i] = " ".join(v[:3] + [repr(float(v[3]) + 0.2)] + v[4:])
    bvh.write_text(head + "Frame Time:" + "\n".join(rows) + "\n")
    checked.clear()
    build([src], out, progress=False, workers=0)
    again = sum(checked)
    assert 0 < again < every
    checked.clear()
    build([src], tmp_path / "fresh", progress=False, workers=0)
    assert sum(checked) == every and _outcome(out) == _outcome(tmp_path / "fresh")


def test_damaged_answers_or_another_checks_are_not_used(sample_corpus, tmp_path, checked, monkeypatch):
    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0)
    first, every = _outcome(out), sum(checked)
    kept = out / PARTS / pair_cache.NAME
    data = bytearray(kept.read_bytes())

    # a bit flipped in an answer: the seal fails, every pair is checked again
    at = data.index(b"[") + 2
    data[at] ^= 1
    kept.write_bytes(bytes(data))
    checked.clear()
    build([src], out, progress=False, workers=0)
    assert sum(checked) == every and _outcome(out) == first

    # cut short, or not this layout
    for damage in (kept.read_bytes()[:-10], b"not a cache"):
        kept.write_bytes(damage)
        checked.clear()
        build([src], out, progress=False, workers=0)
        assert sum(checked) == every and _outcome(out) == first

    # the check's limits changed: answers of the old check are not used
    checked.clear()
    build([src], out, progress=False, workers=0)
    assert sum(checked) == 0
    monkeypatch.setattr(pair_check, "PRUNE_EPS_M", 2 * pair_check.PRUNE_EPS_M)
    checked.clear()
    build([src], out, progress=False, workers=0)
    assert sum(checked) == every and _outcome(out) == first


def test_answers_round_trip_and_clips_without_a_key_are_always_checked(tmp_path):
    """Answers come back to the bit (an infinite error too); a clip without a key (a part written
    before keys were) has its pairs neither kept nor looked up."""
    import numpy as np

    key = np.zeros(3, np.float32)
    prints = [duplicates.Print(i, f"in{i}", 10, key, "", k) for i, k in enumerate(["k0", "k1", ""])]
    todo = [(0, 1, 0.03), (0, 2, 0.03), (0, 1, 0.05)]
    answers = [(0.1 + 0.2, float("inf"), -0.25), (0.01, 0.02, 0.0), (1e-300, 5e-324, 3.0)]
    path = tmp_path / pair_cache.NAME
    pair_cache.save(path, prints, todo, answers)
    got = pair_cache.load(path, prints, todo)
    assert got[1] is None and got[0] == answers[0] and got[2] == answers[2]
    assert pair_cache.load(tmp_path / "none", prints, todo) == [None] * 3


def test_parts_written_before_clip_keys_give_them_from_their_clips(sample_corpus, tmp_path, checked):
    """A part whose plan has no clip keys (written before they were) is planned from its clips
    again, with the same keys: a rebuild over such parts finds the answers kept."""
    from animgan.pipeline.parts import PART_SUFFIX, read_part, write_part

    src = _corpus(sample_corpus, tmp_path / "in")
    out = tmp_path / "out"
    build([src], out, progress=False, workers=0)
    first = _outcome(out)
    stripped = 0
    for part in (out / PARTS).glob(f"*{PART_SUFFIX}"):
        rec, table = read_part(part)
        if rec.get("plan"):
            del rec["plan"]["clip_keys"]
            write_part(part, table, rec)
            stripped += 1
    assert stripped > 20
    checked.clear()
    build([src], out, progress=False, workers=0)
    assert sum(checked) == 0 and _outcome(out) == first
