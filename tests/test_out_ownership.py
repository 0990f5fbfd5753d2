"""OUT is the build's alone (issue 30, part 1): a build refuses a folder holding files it did not
write, an OUT inside or equal to an input or inside another build, an input inside OUT; with
--allow-nonempty-out it writes beside the user's files and never changes or deletes one.  Every
check compares the user's files byte for byte before and after, in a real `animgan` process."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
from reliability_helpers import cli, one_line_failure, sample_bvhs

from animgan.pipeline import outdir
from animgan.schemas import manifest as mf


def tree(folder: Path) -> dict[str, str]:
    """Every file under `folder` (links as their target text) -> its SHA-256."""
    found = {}
    for p in sorted(Path(folder).rglob("*")):
        if p.is_symlink():
            found[str(p.relative_to(folder))] = "-> " + str(p.readlink())
        elif p.is_file():
            found[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return found


@pytest.fixture
def mocap(sample_corpus, tmp_path) -> Path:
    """A user's take folder: three BVH takes and a README."""
    src = tmp_path / "mocap"
    src.mkdir()
    for f in sample_bvhs(sample_corpus)[:3]:
        shutil.copy(f, src / f.name)
    (src / "README.md").write_text("# my takes\n" + "notes " * 5000)
    return src


def _notes(tmp_path: Path, sample_corpus: Path) -> Path:
    notes = tmp_path / "notes"
    (notes / "shards").mkdir(parents=True)
    (notes / "card").mkdir()
    (notes / "README.md").write_text("# my notes\n" + "x" * 49_000)
    shutil.copy(sample_bvhs(sample_corpus)[0], notes / "shards" / "precious_take.bvh")
    (notes / "shards" / "results_2024.csv").write_text("a,b\n1,2\n")
    (notes / "report.json").write_text('{"mine": true}')
    (notes / "card" / "README.md").write_text("my card")
    return notes


def test_a_folder_of_someone_elses_files_is_refused_and_left_byte_identical(mocap, sample_corpus, tmp_path):
    notes = _notes(tmp_path, sample_corpus)
    before = tree(notes)
    r = cli("build", mocap, "-o", notes, "--stages", "none", "-q")
    assert r.returncode == 2 and one_line_failure(r.stderr), r.stderr
    assert "did not write" in r.stderr and "README.md" in r.stderr
    assert tree(notes) == before  # nothing written, nothing deleted, no marker, no lock


def test_the_input_folder_as_out_is_refused_and_untouched(mocap):
    before = tree(mocap)
    for out in (mocap, mocap / "built", mocap / "." / "sub" / ".."):
        r = cli("build", mocap, "-o", out, "--stages", "none", "-q")
        assert r.returncode == 2 and one_line_failure(r.stderr), (out, r.stderr)
        assert "input" in r.stderr
    assert tree(mocap) == before
    # a link to the input is the input
    link = mocap.parent / "link_to_mocap"
    link.symlink_to(mocap, target_is_directory=True)
    r = cli("build", mocap, "-o", link / "out", "--stages", "none", "-q")
    assert r.returncode == 2 and "input" in r.stderr
    assert tree(mocap) == before


def test_an_input_inside_out_and_an_out_inside_a_build_are_refused(mocap, tmp_path):
    out = tmp_path / "out"
    assert cli("build", mocap, "-o", out, "--stages", "none", "-q").returncode == 0
    before = tree(out)
    snap = mf.snapshot(out)
    for args in (
        (snap, "-o", out),  # the build's own files as input
        (mocap, "-o", snap / "shards"),  # nested inside a generation
        (mocap, "-o", out / "sub"),  # nested inside the build folder
    ):
        r = cli("build", *args, "--stages", "none", "-q")
        assert r.returncode == 2 and one_line_failure(r.stderr), (args, r.stderr)
    assert tree(out) == before
    assert mf.read_table(out).num_rows == mf.read_table(snap).num_rows


def test_a_folder_built_before_is_rebuilt_and_an_older_layout_is_refused(mocap, tmp_path):
    out = tmp_path / "out"
    assert cli("build", mocap, "-o", out, "--stages", "none", "-q").returncode == 0
    r = cli("build", mocap, "-o", out, "--stages", "none", "-q")
    assert r.returncode == 0, r.stderr
    # a folder an animgan without generations built: manifest and shards at the top, no marker
    old = tmp_path / "old"
    shutil.copytree(mf.snapshot(out), old)
    (old / ".parts").mkdir()
    before = tree(old)
    r = cli("build", mocap, "-o", old, "--stages", "none", "-q")
    assert r.returncode == 2 and "older animgan" in r.stderr and tree(old) == before


def test_allow_nonempty_out_writes_beside_foreign_files_and_never_changes_them(mocap, sample_corpus, tmp_path):
    notes = _notes(tmp_path, sample_corpus)
    before = tree(notes)
    for _ in range(2):  # the rebuild too
        r = cli("build", mocap, "-o", notes, "--allow-nonempty-out", "--stages", "negatives", "-q")
        assert r.returncode == 0, r.stderr
        after = tree(notes)
        assert {k: after[k] for k in before} == before  # README.md (not the card), shards/*, report.json, card/
    new = set(after) - set(before)
    assert all(n.split("/")[0] in outdir.OURS for n in new), sorted(new)
    assert "README.md" in json.loads((notes / outdir.MARKER).read_text())["foreign"]
    assert mf.read_table(notes).num_rows == 3
    # the user's README is not the card: HF reads the generation's own
    assert (mf.snapshot(notes) / "README.md").read_text().startswith("---\nconfigs:")


def test_a_user_edited_card_is_left_alone(mocap, tmp_path):
    out = tmp_path / "out"
    assert cli("build", mocap, "-o", out, "--stages", "none", "-q").returncode == 0
    card = out / "README.md"
    assert "configs:" in card.read_text()
    card.write_text("# my own description of this data set\n")
    assert cli("build", mocap, "-o", out, "--stages", "none", "-q").returncode == 0
    assert card.read_text() == "# my own description of this data set\n"


def test_the_card_command_and_stages_write_a_new_generation_and_touch_nothing_else(mocap, tmp_path):
    out = tmp_path / "out"
    assert cli("build", mocap, "-o", out, "--stages", "none", "-q").returncode == 0
    first = mf.snapshot(out)
    published = tree(first)
    r = cli("card", out)
    assert r.returncode == 0, r.stderr
    second = mf.snapshot(out)
    assert second != first and (second / "card" / "README.md").is_file()
    assert tree(first) == published  # the generation readers may be on is never changed
    assert tree(second)["manifest.json"] == published["manifest.json"]


def test_exports_never_overwrite_a_file(mocap, tmp_path):
    out = tmp_path / "out"
    assert cli("build", mocap, "-o", out, "--stages", "none", "-q").returncode == 0
    seq_id = mf.read_table(out, columns=["seq_id"]).column("seq_id")[0].as_py()
    for cmd, name in (("export-bvh", "clip.bvh"), ("export-gltf", "clip.glb")):
        target = tmp_path / name
        target.write_text("someone's file")
        r = cli(cmd, out, "--id", seq_id, "-o", target)
        assert r.returncode == 2 and one_line_failure(r.stderr) and "--force" in r.stderr, r.stderr
        assert target.read_text() == "someone's file"
        r = cli(cmd, out, "--id", seq_id, "-o", target, "--force")
        assert r.returncode == 0 and target.read_bytes() != b"someone's file"


def test_old_generations_are_kept_for_their_readers_then_removed_by_inventory(mocap, tmp_path):
    out = tmp_path / "out"
    gens = []
    for _ in range(3):
        assert cli("build", mocap, "-o", out, "--stages", "none", "-q").returncode == 0
        gens.append(mf.snapshot(out))
    assert all(g.is_dir() for g in gens)  # within RETAIN_S: every one kept
    (gens[0] / "shards" / "my_notes.txt").write_text("not animgan's")
    removed = outdir.prune(out, now=1e12)  # long after: all but the current and the previous go
    assert removed == [gens[0].name]
    assert gens[1].is_dir() and gens[2].is_dir()
    assert (gens[0] / "shards" / "my_notes.txt").read_text() == "not animgan's"  # not in the inventory
    assert not (gens[0] / "manifest.json").exists()


def test_result_folders_of_generate_and_evaluate_are_claimed_like_out(tmp_path):
    from animgan.pipeline.outlock import OutUnusable

    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "report.md").write_text("my own report")
    before = tree(theirs)
    for kind in ("generate", "evaluate"):
        with pytest.raises(OutUnusable, match="did not write"):
            outdir.claim_results(theirs, kind)
    assert tree(theirs) == before
    ours = outdir.claim_results(tmp_path / "new", "evaluate")
    (ours / "report.md").write_text("evaluate's report")
    assert outdir.claim_results(ours, "evaluate") == ours  # a rerun into its own folder
    with pytest.raises(OutUnusable):
        outdir.claim_results(ours, "generate")  # another command's folder is not generate's
