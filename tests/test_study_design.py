"""The study's design and numbers: counterbalanced rater orders, the statistics against published
values and brute force, `study create` freezing the three candidates it claims (checked against the
evaluation's machinery and the shards), refusing to overwrite, and `study report` on known answers:
per question, its MOS is SQLite's own AVG over the stored answers, an older study's one-question
answers counting for similarity alone."""

from __future__ import annotations

import json
import sqlite3
from collections import Counter
from itertools import permutations

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("flask")

from test_study_setup import SCHEMA_BEFORE_QUALITY, base_study, fresh_copy  # noqa: E402

from animgan.cli import main  # noqa: E402
from animgan.web.study import design, stats  # noqa: E402
from animgan.web.study.report import analyse  # noqa: E402
from animgan.web.study.store import Answer, Store  # noqa: E402


@pytest.fixture(scope="module")
def study_base(sample_corpus, tmp_path_factory):
    return base_study(sample_corpus, tmp_path_factory)


@pytest.mark.parametrize("t", [2, 3, 4, 5, 6])
def test_williams_rows_balance_positions_and_neighbours(t):
    rows = design.williams(t)
    assert sorted(map(sorted, rows)) == [list(range(t))] * len(rows)  # each row an order of all t
    for pos in range(t):
        assert Counter(r[pos] for r in rows) == {x: len(rows) // t for x in range(t)}
    pairs = Counter((r[i], r[i + 1]) for r in rows for i in range(t - 1))
    assert len(pairs) == t * (t - 1) and len(set(pairs.values())) == 1, pairs  # every ordered pair, equally
    if t == 3:
        assert sorted(rows) == sorted(permutations(range(3)))


def test_rater_orders_are_counterbalanced_and_repeatable():
    n = 12
    for r in range(4):
        order = design.rater_order(n, 3, seed=7, rater_index=r)
        assert sorted(order) == [(f, s) for f in range(n) for s in range(3)]  # every trial once
        blocks = [order[i : i + 3] for i in range(0, len(order), 3)]
        assert all(len({f for f, _ in b}) == 1 for b in blocks)  # a reference's candidates together
        for pos in range(3):  # each candidate 4 times in each position
            assert Counter(b[pos][1] for b in blocks) == {0: 4, 1: 4, 2: 4}
        assert order == design.rater_order(n, 3, seed=7, rater_index=r)  # a resumed rater: the same
    a, b = design.rater_order(n, 3, 7, 0), design.rater_order(n, 3, 7, 1)
    assert [f for f, _ in a] != [f for f, _ in b] and a[:3] != b[:3]
    assert design.rater_order(n, 3, 8, 0) != a
    firsts = Counter(tuple(s for _, s in design.rater_order(n, 3, 7, r)[:3]) for r in range(6))
    assert len(firsts) == 6  # six raters in a row start on six different candidate orders


def test_krippendorff_alpha_matches_the_published_example():
    # Krippendorff (2011), "Computing Krippendorff's alpha-reliability": 4 observers, 12 units
    n = np.nan
    data = np.array(
        [
            [1, 2, 3, 3, 2, 1, 4, 1, 2, n, n, n],
            [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, n, 3],
            [n, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, n],
            [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, n],
        ]
    )
    got = {m: stats.krippendorff_alpha(data, [1, 2, 3, 4, 5], m) for m in ("nominal", "ordinal", "interval")}
    assert got == pytest.approx({"nominal": 0.743, "ordinal": 0.815, "interval": 0.849}, abs=5e-4)
    assert stats.krippendorff_alpha(np.array([[1, 2, 3], [1, 2, 3]]), [1, 2, 3, 4, 5]) == 1.0
    assert stats.krippendorff_alpha(np.array([[1, 2, 3], [n, n, n]]), [1, 2, 3]) is None  # nothing paired


def test_bootstrap_resamples_raters_and_references_jointly():
    rng = np.random.default_rng(3)
    cube = rng.integers(1, 6, (3, 5, 8)).astype(float)
    cube[rng.random(cube.shape) < 0.2] = np.nan
    ci = stats.bootstrap_mos(cube, n_boot=400, seed=11)
    mos = stats.mos(cube)
    assert np.all(ci[:, 0] <= mos) and np.all(mos <= ci[:, 1]) and np.all(ci[:, 1] - ci[:, 0] > 0.1)
    # the einsum over multinomial counts is the crossed resample, draw by draw
    draw = np.random.default_rng(11)
    wr = draw.multinomial(5, np.full(5, 0.2), size=400)
    wf = draw.multinomial(8, np.full(8, 1 / 8), size=400)
    brute = np.array(
        [
            [
                np.nanmean(cube[m][np.ix_(np.repeat(np.arange(5), wr[b]), np.repeat(np.arange(8), wf[b]))])
                for m in range(3)
            ]
            for b in range(400)
        ]
    )
    np.testing.assert_allclose(ci, np.percentile(brute, [2.5, 97.5], axis=0).T)
    flat = np.full((3, 2, 4), 4.0)
    assert stats.bootstrap_mos(flat, 50).tolist() == [[4.0, 4.0]] * 3


def test_paired_tests_and_holm():
    from scipy.stats import wilcoxon

    per_ref = np.array([[3.0, 4.0, 2.5, 5.0, 4.0, 3.5], [2.0, 2.0, 3.0, 1.0, 2.5, 2.0], [3.0, 4.0, 2.5, 5.0, 4.0, 3.5]])
    got = {(r["a"], r["b"]): r for r in stats.paired_tests(per_ref, ["x", "y", "z"])}
    assert got["x", "y"]["p"] == pytest.approx(wilcoxon(per_ref[0], per_ref[1]).pvalue)
    assert got["x", "y"]["mean_difference"] == pytest.approx(np.mean(per_ref[0] - per_ref[1]))
    assert got["x", "z"]["p"] == 1.0 and got["x", "z"]["statistic"] is None  # identical: no difference
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])


def test_create_freezes_the_three_candidates_it_claims(study_base):
    from animgan.model import evaluate as ev
    from animgan.model.sampler import Sampler
    from animgan.ops import kinematics

    doc = json.loads((study_base / "study.json").read_text())
    study = design.load(study_base)
    s = study.settings
    clips, _ = ev.read_clips(s["shards"], "label")
    by_id = {c.seq_id: c for c in clips}
    tests = [c for c in clips if c.split == "test"]
    assert [r.seq_id for r in study.references] == [c.seq_id for c in ev.choose_references(tests, 6, 0)]
    files = sorted(p.stem for p in (study_base / "clips").glob("*.json"))
    assert files == sorted(study.clip_ids()) and len(files) == 6 * 4
    assert set(doc["key"]) == set(files) and all(design.CLIP_ID.fullmatch(f) for f in files)
    stc = Sampler(s["run_stc"])

    def positions(cid):
        p = json.loads((study_base / "clips" / f"{cid}.json").read_text())
        assert p["title"] in ("reference", "motion to rate") and set(p) == {
            "title",
            "fps",
            "n_frames",
            "n_points",
            "bones",
            "positions",
        }
        return np.asarray(p["positions"]).reshape(p["n_frames"], p["n_points"], 3)

    for i, r in enumerate(study.references):
        ref = by_id[r.seq_id]
        assert r.label == ref.provenance.label and ref.split == "test"
        ret, cg, st = r.candidates
        assert [c.method for c in r.candidates] == list(design.METHODS)
        got = by_id[ret.source]  # a real train clip with the reference's label, not the reference
        assert got.seq_id != ref.seq_id and got.split == "train" and got.provenance.label == r.label
        want = kinematics.forward_kinematics(got.rotations, got.root_position, with_end_sites=True)[: ref.n_frames]
        np.testing.assert_allclose(positions(ret.clip), want, atol=6e-5)
        np.testing.assert_allclose(
            positions(r.clip),
            kinematics.forward_kinematics(ref.rotations, ref.root_position, with_end_sites=True),
            atol=6e-5,
        )
        assert st.seed == ev.sample_seed(0, 0, i) and cg.seed == st.seed
        rot, root = stc.sample(ref, 1, st.seed)[0]
        np.testing.assert_allclose(
            positions(st.clip), kinematics.forward_kinematics(rot, root, with_end_sites=True), atol=6e-5
        )
        c_root = positions(cg.clip)[:, 0]
        assert len(c_root) == ref.n_frames and np.abs(c_root[:, [0, 2]]).max() < 1e-3  # C-GAN: no path to follow
        s_step = np.linalg.norm(np.diff(positions(st.clip)[:, 0, [0, 2]], axis=0), axis=1)
        r_step = np.linalg.norm(np.diff(ref.root_position[:, [0, 2]], axis=0), axis=1)
        np.testing.assert_allclose(s_step, r_step, atol=1e-3)  # STC-GAN: the reference's path (turned)


def test_create_never_overwrites_and_leaves_no_temporary(study_base, tmp_path, capsys):
    s = design.load(study_base).settings
    argv = ["study", "create", s["run_stc"], "--cgan-run", s["run_cgan"], "--shards", s["shards"], "-n", "2"]
    existing = tmp_path / "taken"
    existing.mkdir()
    (existing / "mine.txt").write_text("keep")
    assert main([*argv, "-o", str(existing)]) == 2
    assert "never overwritten" in capsys.readouterr().err
    assert [p.name for p in existing.iterdir()] == ["mine.txt"]
    swapped = ["study", "create", s["run_cgan"], "--cgan-run", s["run_stc"], "--shards", s["shards"]]
    assert main([*swapped, "-o", str(tmp_path / "new")]) == 2  # the runs the wrong way round
    assert "not the stc run" in capsys.readouterr().err
    assert main([*argv, "-o", str(tmp_path / "two")]) == 0
    assert len(design.load(tmp_path / "two").references) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken", "two"]  # no temporary folder left


def test_report_from_known_answers(study_base, tmp_path):
    study_dir = fresh_copy(study_base, tmp_path / "s")
    study = design.load(study_dir)
    store = Store(study_dir / design.ANSWERS_FILE)
    store.init()
    score = {"retrieval": 4, "cgan": 2, "stc": 5}
    quality = {"retrieval": 5, "cgan": 3, "stc": 4}
    for k, name in enumerate(["ann", "bo", "cy"]):
        index, _ = store.invite(name, f"hash of {name}'s token", "t")
        trials = study.trials(index)
        for t in trials[: len(trials) - k]:  # cy leaves two unanswered
            bump = (t.position + k) % 2  # raters disagree by a point now and then
            row = Answer(
                name,
                t.reference.seq_id,
                t.candidate.method,
                t.candidate.clip,
                t.position,
                score[t.candidate.method] - bump,
                quality[t.candidate.method] - (t.position + k) % 3,
                "t",
            )
            store.add(row, [x.candidate.clip for x in trials])
    answers = store.answers()
    assert len(answers) == 3 * 18 - 3
    res = analyse(study, answers, n_boot=300)
    for m in design.METHODS:
        for key in ("similarity", "quality"):
            got = res["questions"][key]["mos"][m]
            mine = [getattr(a, key) for a in answers if a.method == m]
            assert got["mean"] == pytest.approx(np.mean(mine)) and got["answers"] == len(mine)
            assert got["lo"] <= got["mean"] <= got["hi"]
    assert res["mos"] == res["questions"]["similarity"]["mos"]  # the old key: similarity, as before
    assert res["questions"]["quality"]["mos"]["retrieval"]["mean"] > res["questions"]["quality"]["mos"]["cgan"]["mean"]
    assert res["n_raters"] == 3 and res["raters_complete"] == 1
    stc_cgan = res["paired"][0]
    assert (stc_cgan["a"], stc_cgan["b"]) == ("stc", "cgan") and stc_cgan["mean_difference"] > 2
    assert 0.3 < res["agreement"]["krippendorff_alpha_ordinal"] <= 1
    assert main(["study", "report", str(study_dir), "-o", str(tmp_path / "rep")]) == 0
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["mos.png", "report.md", "results.json"]
    assert (tmp_path / "rep" / "mos.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "rep" / "report.md").read_text()
    assert f"| STC-GAN | {res['mos']['stc']['mean']:.2f} |" in md and "Krippendorff" in md
    assert design.QUALITY_QUESTION in md and design.QUESTION in md
    empty = fresh_copy(study_base, tmp_path / "e")
    assert main(["study", "report", str(empty)]) == 2  # nothing answered yet


def _sql_mos(db_path) -> dict:
    """{question: {method: (AVG, COUNT)}} straight from SQLite (AVG and COUNT skip NULLs)."""
    with sqlite3.connect(db_path) as db:
        cols = {r[1] for r in db.execute("PRAGMA table_info(answers)")}
        out = {}
        for key, column in (("similarity", "score"), ("quality", "quality")):
            if column not in cols:
                out[key] = {}
                continue
            q = f"SELECT method, AVG({column}), COUNT({column}) FROM answers GROUP BY method"
            out[key] = {m: (avg, n) for m, avg, n in db.execute(q) if n}
    return out


def _reported(res: dict, key: str) -> dict:
    return {m: (r["mean"], r["answers"]) for m, r in res["questions"][key]["mos"].items() if r["answers"]}


def _same(reported: dict, sql: dict) -> bool:
    """The same methods, the same counts and the same means (to rounding)."""
    means = {m: avg for m, (avg, _) in sql.items()}
    return {m: n for m, (_, n) in reported.items()} == {m: n for m, (_, n) in sql.items()} and {
        m: avg for m, (avg, _) in reported.items()
    } == pytest.approx(means, abs=1e-12)


def test_report_mos_per_question_is_the_sql_average(study_base, tmp_path, capsys):
    study_dir = fresh_copy(study_base, tmp_path / "s")
    study = design.load(study_dir)
    db_path = study_dir / design.ANSWERS_FILE
    with sqlite3.connect(db_path) as db:  # an older study: ann rated 7 clips, for similarity alone
        db.executescript(SCHEMA_BEFORE_QUALITY)
        db.execute("INSERT INTO raters (name, registered) VALUES ('ann', 't')")
        for t in study.trials(0)[:7]:
            row = ("ann", t.reference.seq_id, t.candidate.method, t.candidate.clip, t.position, 1 + t.position % 5)
            db.execute(
                "INSERT INTO answers (rater, reference, method, clip, position, score, answered_at) "
                "VALUES (?, ?, ?, ?, ?, ?, 't')",
                row,
            )
    # reported as it is, never served since: similarity only, and the file is not changed
    before = db_path.read_bytes()
    assert main(["study", "report", str(study_dir), "-o", str(tmp_path / "old")]) == 0
    assert db_path.read_bytes() == before
    old = json.loads((tmp_path / "old" / "results.json").read_text())
    assert _same(_reported(old, "similarity"), _sql_mos(db_path)["similarity"])
    assert sum(n for _, n in _reported(old, "similarity").values()) == 7 and _reported(old, "quality") == {}
    assert old["n_similarity_only"] == 7 and old["mos"] == old["questions"]["similarity"]["mos"]
    assert "n/a" in (tmp_path / "old" / "report.md").read_text()  # no quality answers yet

    store = Store(db_path)
    store.init()  # as `study serve` opens it: the quality column added, ann's answers kept
    rng = np.random.default_rng(5)
    for name in ("ann", "bo", "cy"):
        index, _ = store.invite(name, f"hash of {name}'s token", "t")
        order = study.trials(index)
        for t in order[len(store.answered(name)) : len(order) - index]:  # cy leaves two, bo one
            sim, qual = (int(x) for x in rng.integers(1, 6, 2))
            answer = Answer(name, t.reference.seq_id, t.candidate.method, t.candidate.clip, t.position, sim, qual, "t")
            store.add(answer, [x.candidate.clip for x in order])
    assert main(["study", "report", str(study_dir), "-o", str(tmp_path / "rep")]) == 0
    res = json.loads((tmp_path / "rep" / "results.json").read_text())
    sql = _sql_mos(db_path)
    for key in ("similarity", "quality"):
        assert _same(_reported(res, key), sql[key]), (key, _reported(res, key), sql[key])
        for r in res["questions"][key]["mos"].values():
            assert r["lo"] <= r["mean"] <= r["hi"]
    assert sum(n for _, n in sql["quality"].values()) == 3 * 18 - 3 - 7  # ann's first 7: similarity only
    assert res["n_answers"] == 3 * 18 - 3 and res["n_similarity_only"] == 7
    assert res["mos"] == res["questions"]["similarity"]["mos"]  # the old keys, read as before
    assert res["paired"] == res["questions"]["similarity"]["paired"]
    md = (tmp_path / "rep" / "report.md").read_text()
    for m, name in design.METHOD_NAMES.items():
        s, q = res["questions"]["similarity"]["mos"][m], res["questions"]["quality"]["mos"][m]
        assert f"| {name} | {s['mean']:.2f} | {s['lo']:.2f} - {s['hi']:.2f} | {s['answers']} | {q['mean']:.2f} |" in md
    assert "### Quality" in md and "7 given before the quality question" in md
    out = capsys.readouterr().out
    assert out.count("STC-GAN") == 4 and "Quality" in out  # two reports, both questions each
