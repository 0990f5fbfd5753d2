"""Reliability, third round (issue 30, parts 8 and 9): pathological numbers and the messages that
report them.  Rates and magnitudes no source could have are refused per input in one line naming
the file (never an internal error, a traceback or a numpy warning); a pickled torch file is
refused in plain words; no control character reaches a refusal line; the data set card escapes
what users wrote; Ctrl-C right after start exits 130 without a traceback from any process.

Every bad file is made from files the project's own writers wrote (the sample corpus), and the
CLI runs as a user runs it, in its own process, where stderr is what a terminal would show."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import robustness_corpus as rc  # noqa: E402
from reliability_helpers import cli, sample_bvhs  # noqa: E402

from animgan.adapters.base import AdapterError, adapter_for, printable  # noqa: E402

FRAME_TIMES = ("1e-300", "0", "-0.01", "1e300")


# ------------------------------------------------------------------------------ bad files
def _motion_start(lines: list[str]) -> int:
    return next(k for k, ln in enumerate(lines) if ln.startswith("Frame Time")) + 1


def _bvh_with_frame_time(src: Path, dst: Path, value: str) -> Path:
    dst.write_text(re.sub(r"^Frame Time:.*$", f"Frame Time: {value}", src.read_text(), count=1, flags=re.M))
    return dst


def _bvh_with_value(src: Path, dst: Path, frame: int, channel: int, value: str) -> Path:
    """`src` with one number of its motion block replaced (channel 0: the root's Xposition,
    3: its first rotation channel, in the sample rigs)."""
    lines = src.read_text().split("\n")
    k = _motion_start(lines) + frame
    cells = lines[k].split()
    cells[channel] = value
    lines[k] = " ".join(cells)
    dst.write_text("\n".join(lines))
    return dst


def _copy_sidecars(src: Path, dst: Path) -> None:
    """The sidecars of a sample file beside its damaged copy, renamed to match (as the
    robustness corpus does), so the same adapter reads it the same way."""
    sfx = rc.suffix_of(src)
    for side in rc.sidecars_of(src):
        shutil.copyfile(side, dst.parent / (dst.name[: -len(sfx)] + side.name[len(src.name) - len(sfx) :]))


def _vicon_with_marker(src: Path, dst: Path, value: str) -> Path:
    """A Nexus CSV with one marker coordinate of its Trajectories data replaced."""
    lines = src.read_text().split("\n")
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Trajectories")) + 8  # a data row
    cells = lines[k].split(",")
    cells[2] = value
    lines[k] = ",".join(cells)
    dst.write_text("\n".join(lines))
    _copy_sidecars(src, dst)
    return dst


def _vicon_without(src: Path, dst: Path, markers: tuple[str, ...]) -> Path:
    """A Nexus CSV whose `markers` are gaps in every frame (blank cells)."""
    lines = src.read_text().split("\n")
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Trajectories"))
    cols = {j + d for j, n in enumerate(lines[k + 2].split(",")) if n.split(":")[-1] in markers for d in range(3)}
    for r in range(k + 5, len(lines)):
        if not lines[r].strip():
            break
        lines[r] = ",".join("" if j in cols else c for j, c in enumerate(lines[r].split(",")))
    dst.write_text("\n".join(lines))
    _copy_sidecars(src, dst)
    return dst


def _joint_csv_without_knees(src: Path, dst: Path) -> Path:
    """A joint CSV whose knee columns are empty, its mapping without a unit (so the unit is
    detected from the legs, which then have no length)."""
    lines = [ln for ln in src.read_text().split("\n") if ln.strip()]
    cols = {j for j, h in enumerate(lines[0].split(",")) if h.startswith(("l_knee", "r_knee"))}
    rows = [lines[0]] + [",".join("" if j in cols else c for j, c in enumerate(r.split(","))) for r in lines[1:]]
    dst.write_text("\n".join(rows) + "\n")
    _copy_sidecars(src, dst)
    mapping = dst.with_suffix(".mapping.json")
    mapping.write_text(json.dumps({k: v for k, v in json.loads(mapping.read_text()).items() if k != "units"}))
    return dst


def _mmm_with(src: Path, dst: Path, tag: str, edit) -> Path:
    """An MMM file with each <tag> text replaced by edit(index, text)."""
    texts = iter(range(10**9))
    dst.write_text(
        re.sub(rf"<{tag}>([^<]*)</{tag}>", lambda m: f"<{tag}>{edit(next(texts), m.group(1))}</{tag}>", src.read_text())
    )
    _copy_sidecars(src, dst)
    return dst


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> dict[str, list[Path]]:
    """One short file of every writer-backed format (adapter name -> files)."""
    return rc.write_small_corpus(tmp_path_factory.mktemp("numbers_good"), seconds=2.0, per_format=1)


@pytest.fixture(scope="module")
def refused(sample_corpus, small, tmp_path_factory):
    """`animgan build` over one good BVH and files with absurd numbers: (stdout, stderr, the
    report, files by name)."""
    folder = tmp_path_factory.mktemp("numbers_bad")
    bvh = sample_bvhs(sample_corpus)[0]
    files = {f"frame_time_{v}": _bvh_with_frame_time(bvh, folder / f"frame_time_{v}.bvh", v) for v in FRAME_TIMES}
    files.update(
        rotation_1e308=_bvh_with_value(bvh, folder / "rotation_1e308.bvh", 5, 3, "1e308"),
        rotation_1e7=_bvh_with_value(bvh, folder / "rotation_1e7.bvh", 5, 3, "1e7"),
        position_1e308=_bvh_with_value(bvh, folder / "position_1e308.bvh", 5, 0, "1e308"),
        value_nan=_bvh_with_value(bvh, folder / "value_nan.bvh", 5, 3, "nan"),
        vicon_1e308=_vicon_with_marker(small["vicon"][0], folder / "marker_1e308_pig.csv", "1e308"),
        mmm_root_1e308=_mmm_with(
            small["mmm"][0], folder / "root_1e308_mmm.xml", "RootPosition", lambda i, t: "1e308 0 0" if i == 7 else t
        ),
    )
    # odd but not absurd: gaps where numpy's nan-reductions warned on an empty slice
    files.update(joint_csv_no_knees=_joint_csv_without_knees(small["joint_csv"][0], folder / "no_knees_joints.csv"))
    shutil.copyfile(bvh, folder / "good.bvh")
    _vicon_without(small["vicon"][0], folder / "no_head_pig.csv", ("LFHD", "RFHD", "LBHD", "RBHD"))  # read
    out = tmp_path_factory.mktemp("numbers_out") / "out"
    r = cli("build", folder, "-o", out, "--workers", "2", "--stages", "none", "-q")
    assert r.returncode == 0, r.stderr
    (report,) = out.rglob("report.json")
    return r.stdout, r.stderr, json.loads(report.read_text()), files


def _reason(refused, name: str) -> str:
    stdout, _, report, files = refused
    path = str(files[name])
    (reason,) = [f["reason"] for f in report["failures"] if f["path"] == path]
    assert reason.startswith(path + ": ") and "internal error" not in reason, reason
    assert "Traceback" not in json.dumps(report.get("warnings", {}).get(path, [])), report["warnings"][path]
    assert [ln.strip() for ln in stdout.splitlines() if path in ln] == [reason]  # one line on the console
    return reason


# ------------------------------------------------------------------------------ rates and magnitudes
@pytest.mark.parametrize("value", FRAME_TIMES)
def test_an_absurd_frame_time_is_refused_in_one_line_naming_the_file(refused, value):
    """1e-300 s made the anti-alias filter's matrix singular ("internal error LinAlgError" with a
    traceback in report.json); 0, negative and 1e300 had their own wording.  Now one rule."""
    reason = _reason(refused, f"frame_time_{value}")
    assert f"Frame Time {float(value):g} s is not a usable rate (must give 1-10000 fps)" in reason, reason


def test_absurd_rotations_and_positions_are_refused_and_nan_still_is(refused):
    """A rotation of 1e308 degrees was read as a one-frame glitch of the motion; 1e7 degrees
    (2,800 turns) is no motion either; a position of 1e308 overflowed the kinematics."""
    assert re.search(r": frame 5: \S+ [XYZ]rotation is 1e\+308 degrees", _reason(refused, "rotation_1e308"))
    assert re.search(r"[XYZ]rotation is 1e\+07 degrees \(beyond 1,000,000\)", _reason(refused, "rotation_1e7"))
    assert re.search(r": frame 5: \S+ Xposition is 1e\+308 file units", _reason(refused, "position_1e308"))
    assert "non-finite value" in _reason(refused, "value_nan")
    assert "corrupt data" in _reason(refused, "vicon_1e308") and "marker" in _reason(refused, "vicon_1e308")
    assert "<RootPosition> value 1e+308 mm" in _reason(refused, "mmm_root_1e308")


def test_no_numpy_warning_or_traceback_reaches_the_console(refused):
    """The Plug-in Gait rules squared 1e308 markers, the BVH kinematics summed 1e308 positions,
    the clip writer cast 1e308 to float32, the up axis and unit detection took the mean and
    median of no frame: RuntimeWarnings on the build's stderr."""
    _, stderr, report, files = refused
    assert "Warning" not in stderr and "Traceback" not in stderr, stderr
    assert {f["path"] for f in report["failures"]} == {str(p) for p in files.values()}  # the others read
    assert "legs have no length" in _reason(refused, "joint_csv_no_knees")


def _smpl_rate(src: Path, dst: Path) -> Path:
    d = dict(np.load(src, allow_pickle=False))
    np.savez(dst, **{**d, "mocap_framerate": np.float64(1e300)})
    return dst


def _motive_rate(src: Path, dst: Path) -> Path:
    dst.write_text(re.sub(r"Export Frame Rate,[^,]*", "Export Frame Rate,1e-300", src.read_text(), count=1))
    _copy_sidecars(src, dst)
    return dst


def _nexus_rate(src: Path, dst: Path) -> Path:
    lines = src.read_text().split("\n")
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Trajectories")) + 1  # its rate line
    lines[k] = "1e300" + lines[k][len(lines[k].split(",")[0]) :]
    dst.write_text("\n".join(lines))
    _copy_sidecars(src, dst)
    return dst


def _joint_csv_times(src: Path, dst: Path) -> Path:
    head, *rows = [ln for ln in src.read_text().split("\n") if ln.strip()]
    scaled = [",".join([repr(float(r.split(",")[0]) * 1e-300), *r.split(",")[1:]]) for r in rows]
    dst.write_text("\n".join([head, *scaled]) + "\n")
    _copy_sidecars(src, dst)
    return dst


def _mmm_times(src: Path, dst: Path) -> Path:
    return _mmm_with(src, dst, "Timestep", lambda i, t: repr(float(t) * 1e-300))


def _c3d_rate(src: Path, dst: Path) -> Path:
    import ezc3d

    from animgan.pipeline.samples import vicon as sample_vicon

    c = ezc3d.c3d(str(src))
    labels = list(c["parameters"]["POINT"]["LABELS"]["value"])
    xyz = np.transpose(np.asarray(c["data"]["points"])[:3], (2, 1, 0))
    sample_vicon.write_c3d(dst, labels, xyz, 1e30, sample_vicon.sample_measurements())
    return dst


RATE_CASES = {
    "smpl": ("rate_poses.npz", _smpl_rate),
    "optitrack": ("rate_motive.csv", _motive_rate),
    "vicon": ("rate_pig.csv", _nexus_rate),
    "joint_csv": ("rate_joints.csv", _joint_csv_times),
    "mmm": ("rate_mmm.xml", _mmm_times),
    "c3d": ("rate_pig.c3d", _c3d_rate),
}


@pytest.mark.parametrize("fmt", sorted(RATE_CASES))
def test_every_format_refuses_an_absurd_rate_where_it_reads_it(small, tmp_path, fmt):
    """AMASS's mocap_framerate, Motive's Export Frame Rate, the Nexus rate line, a joint CSV's
    time column, MMM's Timesteps, C3D's POINT:RATE: one shared bound (core.limits), refused by
    the adapter itself (before: read, then an internal error in the resampling)."""
    if fmt not in small:
        pytest.skip(f"no {fmt} writer here (ezc3d missing?)")
    name, make = RATE_CASES[fmt]
    path = make(small[fmt][0], tmp_path / name)
    adapter = adapter_for(path)
    assert adapter is not None and adapter.name == fmt
    with pytest.raises(AdapterError) as e:
        list(adapter.read(path))
    assert str(e.value).startswith(str(path) + ": ") and "not a usable rate" in str(e.value), e.value
    assert "1-10000 fps" in str(e.value)


# ------------------------------------------------------------------------------ messages
def _pickled_pt(path: Path) -> Path:
    """A torch file with the SMPL parameters' names (so the SMPL adapter claims it) and an
    object that only unpickling could build."""
    torch = pytest.importorskip("torch")
    params = {"global_orient": torch.zeros(4, 3), "body_pose": torch.zeros(4, 63), "transl": torch.zeros(4, 3)}
    torch.save({"smpl_params_global": params, "scale": Fraction(1, 3)}, path)
    return path


def test_a_pickled_torch_file_is_refused_in_plain_words(tmp_path):
    """torch's message was cut at "Re-running `torch.load` with `weights_only` set to `False`",
    which reads as advice to unpickle the file."""
    path = _pickled_pt(tmp_path / "objects.pt")
    adapter = adapter_for(path)
    assert adapter is not None and adapter.name == "smpl"
    with pytest.raises(AdapterError) as e:
        list(adapter.read(path))
    msg = str(e.value)
    assert msg.startswith(f"{path}: holds pickled Python objects (it names fractions.Fraction)"), msg
    assert "animgan will not unpickle" in msg
    assert "weights_only" not in msg and "False" not in msg and "\x1b" not in msg


def test_printable_escapes_control_characters():
    assert printable("a\x1b[1mb\x1b[0m\nc\rd\x9b") == "a\\x1b[1mb\\x1b[0m\\nc\\rd\\x9b"
    assert printable("tab\tstays, é too") == "tab\tstays, é too"
    assert printable("H\udcefps") == "H\\xefps"  # an undecodable byte of a file name, as before


def test_no_control_character_reaches_a_refusal_line(tmp_path):
    """torch's refusal carried raw ANSI escapes (bold), and a file name may hold ESC or a
    newline: on the console and in report.json each refusal stays one plain line."""
    src = tmp_path / "in"
    src.mkdir()
    (src / "red\x1b[31mname.bvh").write_text("HIERARCHY\nnot a hierarchy\n")
    (src / "two\nlines.bvh").write_text("HIERARCHY\nnot a hierarchy\n")
    names = 2
    try:
        _pickled_pt(src / "objects.pt")
        names += 1
    except pytest.skip.Exception:
        pass
    out = tmp_path / "out"
    r = cli("build", src, "-o", out, "--workers", "1", "--stages", "none", "-q")
    assert r.returncode == 0, r.stderr
    (report,) = out.rglob("report.json")
    reasons = [f["reason"] for f in json.loads(report.read_text())["failures"]]
    assert len(reasons) == names
    for text in (r.stdout, r.stderr, *reasons):
        assert "\x1b" not in text and "\r" not in text, text
    for reason in reasons:
        assert "\n" not in reason and reason in r.stdout, reason
    assert any("red\\x1b[31mname.bvh" in x for x in reasons) and any("two\\nlines.bvh" in x for x in reasons)


def test_the_card_escapes_labels_styles_and_names(sample_corpus, tmp_path):
    """card/README.md embedded the label `<img src=x onerror=alert(1)>` as live HTML, and a `|`
    split its table cell."""
    from animgan.pipeline.build import build
    from animgan.pipeline.card import write_card

    src = tmp_path / "set<b>|x"  # the data set's name is its folder's
    src.mkdir()
    shutil.copyfile(sample_bvhs(sample_corpus)[0], src / "take.bvh")
    label = "<img src=x onerror=alert(1)>"
    (src / "take.labels.json").write_text(json.dumps({"label": label, "style": "a|b"}))
    build([src], tmp_path / "out", progress=False, workers=0)
    text = write_card(tmp_path / "out").read_text()
    assert "<img" not in text and "<b>" not in text and "&lt;img src=x onerror=alert(1)&gt;" in text
    assert "a\\|b" in text and "a|b" not in text
    assert "set&lt;b&gt;\\|x" in text
    rows = [ln for ln in text.splitlines() if "onerror" in ln]
    assert rows and all(ln.count("|") - ln.count("\\|") == 5 for ln in rows)  # four cells each


# ------------------------------------------------------------------------------ Ctrl-C at start
# The console script's entry point (pyproject: animgan = "animgan.__main__:run"), called the way
# the script calls it, after a byte on stdout: the delay is counted from when the program runs,
# not from the interpreter's own start-up (its site imports), which no program can guard.
_ENTRY = "import os, sys; from animgan.__main__ import run; os.write(1, b'R'); sys.argv[0] = 'animgan'; sys.exit(run())"


def _interrupted_build(src: Path, out: Path, delay: float) -> tuple[int, str]:
    """(exit status, stderr) of `animgan build` sent SIGINT `delay` s after it started running."""
    p = subprocess.Popen(
        [sys.executable, "-c", _ENTRY, "build", str(src), "-o", str(out), "-q"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        assert p.stdout is not None and p.stdout.read(1) == b"R"
        time.sleep(delay)
        os.killpg(p.pid, signal.SIGINT)  # what a terminal sends its foreground job
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    return p.returncode, err.decode(errors="replace")


def test_ctrl_c_right_after_start_exits_130_without_a_traceback(sample_corpus, tmp_path):
    """A terminal's Ctrl-C reaches every process of the job: the fork server printed a
    KeyboardInterrupt traceback from its preload, a half-imported numpy turned the CLI's own
    handling into a RecursionError (exit 1), a worker stopped while it started printed one.
    Several moments of the start: the imports, the fork server's preload, the pool's start."""
    for k, delay in enumerate((0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.45)):
        code, err = _interrupted_build(sample_corpus / "bvh", tmp_path / f"out{k}", delay)
        assert code == 130, (delay, err)
        assert "Traceback" not in err and "Error" not in err, (delay, err)
        # at most the one line (none when it comes before the CLI is loaded: nothing was done yet)
        assert all(ln.startswith("animgan: interrupted") for ln in err.strip().splitlines()), (delay, err)


def test_the_cli_turns_an_interruption_inside_another_error_into_one_line(capsys, monkeypatch):
    """A library that raises its own error while a Ctrl-C unwinds (an import interrupted
    halfway) is still an interruption: exit 130, one line."""
    from animgan import cli

    def interrupted_import(a):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ImportError("partially initialized module 'numpy'") from None

    monkeypatch.setattr(cli, "_run", interrupted_import)
    handler = signal.getsignal(signal.SIGINT)
    try:
        assert cli.main(["info", "x"]) == 130
    finally:
        signal.signal(signal.SIGINT, handler)  # main ignores a second Ctrl-C as it exits
    assert capsys.readouterr().err == "animgan: interrupted\n"
