"""Bad inputs made from good files, and a sandboxed checker that feeds them to the adapters.

Nothing here is committed as data: every bad file is generated, in a temporary folder, from the
project's own sample-corpus writers (small takes, so hundreds of variants stay cheap) or from the
shared real files.  `check_files` runs the adapters in a child process under a memory cap and a
per-file alarm, so a hang, a native crash or unbounded allocation is observed as such instead of
taking the test run down.  Used by tests/test_robustness_*.py and benchmarks/robustness_report.py.

Long on purpose: it is a catalogue (one small generator per kind of damage, per format) with one
checker; a generator is easiest to review next to the others of its format.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
CHECK_TIMEOUT_S = 20  # one file; the real parsers take well under a second on these
MEMORY_CAP_BYTES = 3 * 1024**3  # address-space cap of the checker child: unbounded growth -> MemoryError


# ------------------------------------------------------------------------------- good files
def small_motions(seconds: float = 2.0):
    """The sample corpus's motions cut to `seconds` (every action, rate and rig)."""
    from animgan.pipeline.sample_corpus import SampleMotion, motions

    out = []
    for m in motions(seed=0):
        n = max(12, int(seconds * m.fps))
        out.append(SampleMotion(m.name, m.label, m.style, m.subject, m.fps, m.rotations[:n], m.root_position[:n]))
    return out


def write_small_corpus(folder: Path, seconds: float = 2.0, per_format: int = 2) -> dict[str, list[Path]]:
    """Every sample writer's files for short motions, `per_format` data files of each adapter:
    adapter name -> data files (their sidecars beside them)."""
    from animgan.adapters.base import adapter_for
    from animgan.pipeline.samples import writers

    folder = Path(folder)
    found: dict[str, list[Path]] = {}
    ms = small_motions(seconds)
    for name, fn in sorted(writers().items()):
        if name.startswith("video"):
            continue  # the video writer (if any) is someone else's, and slow
        sub = folder / name
        sub.mkdir(parents=True, exist_ok=True)
        for m in ms:
            made = [(f, adapter_for(f)) for f in fn(m, sub)]
            for f, a in made:
                if a is not None and len(found.get(a.name, [])) < per_format:
                    found.setdefault(a.name, []).append(f)
            if (
                all(len(found.get(a.name, [])) >= per_format for _, a in made if a is not None)
                and any(a is not None for _, a in made)
                and _enough(name, found, per_format)
            ):
                break
    return found


# writer module -> the adapters its files go to (the Vicon writer makes both CSV and C3D)
_WRITER_ADAPTERS = {"vicon": ("vicon", "c3d")}


def _enough(writer: str, found: dict[str, list[Path]], n: int) -> bool:
    return all(len(found.get(a, [])) >= n for a in _WRITER_ADAPTERS.get(writer, ()))


def good_files(folder: Path) -> dict[str, list[Path]]:
    """adapter name -> files in `folder` an adapter claims (e.g. the sample corpus, shared data)."""
    from animgan.adapters.base import adapter_for

    out: dict[str, list[Path]] = {}
    for f in sorted(Path(folder).rglob("*")):
        if f.is_file() and not f.name.startswith("."):
            a = adapter_for(f)
            if a is not None:
                out.setdefault(a.name, []).append(f)
    return out


# ------------------------------------------------------------------------------- bad inputs
@dataclass
class Bad:
    kind: str  # what was done to the file
    source: str  # the good file it came from ("" for made from nothing)
    data: bytes
    suffix: str  # the name ending that selects the adapter (".bvh", "_mmm.xml", ...)


def suffix_of(path: Path) -> str:
    n = path.name.lower()
    for s in ("_mmm.xml", "_motive.csv", "_pig.csv", "_joints.csv"):
        if n.endswith(s):
            return s
    return path.suffix.lower()


def _numeric_spans(text: str) -> list[tuple[int, int]]:
    return [m.span() for m in re.finditer(r"(?<![\w.])-?\d+\.\d+(?:[eE][-+]?\d+)?(?![\w.])", text)]


def generic_mutations(path: Path, rng: random.Random, n_trunc: int = 12) -> list[Bad]:
    """Format-independent damage: truncation at many offsets, empty, garbage, encodings, NaN/inf."""
    data = path.read_bytes()
    sfx = suffix_of(path)
    src = str(path)
    out = [
        Bad("empty", src, b"", sfx),
        Bad("garbage", src, rng.randbytes(min(len(data), 4096) or 64), sfx),
        Bad("garbage-large", src, rng.randbytes(256 * 1024), sfx),
        Bad("nul-bytes", src, b"\x00" * 1024, sfx),
    ]
    # truncation: very short prefixes (inside the header) and spread over the whole file
    offsets = sorted({1, 2, 7, 16, 100, 512, *(rng.randrange(1, max(2, len(data))) for _ in range(n_trunc))})
    out += [Bad("truncated", src, data[:k], sfx) for k in offsets if k < len(data)]
    if sfx != ".c3d":
        text = data.decode("utf-8", errors="replace")
        out.append(Bad("utf-16", src, text.encode("utf-16"), sfx))
        out.append(Bad("utf-16-no-bom", src, text.encode("utf-16-le"), sfx))
        out.append(Bad("latin-1-bytes", src, data.replace(b"Hips", b"H\xefps\xe9", 3).replace(b"a", b"\xe4", 5), sfx))
        spans = _numeric_spans(text[:200000])
        for token in ("nan", "inf", "-inf", "1e308", "1e400", "-0"):
            if spans:
                t = text
                for a, b in sorted(rng.sample(spans, min(3, len(spans))), reverse=True):
                    t = t[:a] + token + t[b:]
                out.append(Bad(f"value-{token}", src, t.encode(), sfx))
        lines = text.splitlines(keepends=True)
        if len(lines) > 4:
            k = rng.randrange(len(lines) // 2, len(lines))
            out.append(Bad("line-dropped", src, "".join(lines[:k] + lines[k + 1 :]).encode(), sfx))
            out.append(Bad("line-duplicated", src, "".join(lines[:k] + [lines[k]] * 3 + lines[k:]).encode(), sfx))
            short = lines[k].split()
            if len(short) > 2:
                out.append(
                    Bad(
                        "value-dropped",
                        src,
                        "".join(lines[:k] + [" ".join(short[:-1]) + "\n"] + lines[k + 1 :]).encode(),
                        sfx,
                    )
                )
    return out


def _sub(text: str, pattern: str, repl: str, count: int = 1) -> str:
    return re.sub(pattern, repl, text, count=count, flags=re.MULTILINE)


def bvh_mutations(path: Path) -> list[Bad]:
    t = path.read_text()
    src, s = str(path), ".bvh"
    joints = re.findall(r"^\s*JOINT\s+(\S+)", t, flags=re.MULTILINE)
    root = re.search(r"^\s*ROOT\s+(\S+)", t, flags=re.MULTILINE).group(1)
    cases = {
        "frames-zero": _sub(t, r"^Frames:.*$", "Frames: 0"),
        "frames-negative": _sub(t, r"^Frames:.*$", "Frames: -5"),
        "frames-huge": _sub(t, r"^Frames:.*$", "Frames: 1000000000000"),
        "frames-more-than-data": _sub(t, r"^Frames:\s*(\d+)", "Frames: 99999"),
        "frames-not-a-number": _sub(t, r"^Frames:.*$", "Frames: many"),
        "frame-time-zero": _sub(t, r"^Frame Time:.*$", "Frame Time: 0"),
        "frame-time-negative": _sub(t, r"^Frame Time:.*$", "Frame Time: -0.01"),
        "frame-time-huge": _sub(t, r"^Frame Time:.*$", "Frame Time: 1e300"),
        "frame-time-nan": _sub(t, r"^Frame Time:.*$", "Frame Time: nan"),
        "channels-count-wrong": _sub(t, r"CHANNELS 3 (\w+) (\w+) (\w+)", r"CHANNELS 4 \1 \2 \3"),
        "channels-count-huge": _sub(t, r"CHANNELS 3", "CHANNELS 99999999999"),
        "channels-unknown-name": _sub(t, r"CHANNELS 3 (\w+)", r"CHANNELS 3 Wrotation"),
        "channels-repeated": _sub(t, r"CHANNELS 3 (\w+) (\w+) (\w+)", r"CHANNELS 3 \1 \1 \1"),
        "joint-removed": re.sub(
            r"JOINT [^\n]*\n(\s*)\{\n\s*OFFSET[^\n]*\n\s*CHANNELS[^\n]*\n", r"JOINT Extra\n\1{\n", t, count=1
        ),
        "joint-extra-channels": _sub(
            t, r"CHANNELS 3 (\w+) (\w+) (\w+)", r"CHANNELS 6 Xposition Yposition Zposition \1 \2 \3"
        ),
        "brace-unbalanced-open": t.replace("}", "", 1),
        "brace-unbalanced-close": t.replace("{", "", 1),
        "brace-extra-close": t.replace("MOTION", "}\n}\nMOTION", 1),
        "cycle-joint-reuses-root-name": _sub(t, rf"JOINT {re.escape(joints[3])}\b", f"JOINT {root}")
        if len(joints) > 3
        else t,
        "cycle-joint-reuses-parent-name": _sub(t, rf"JOINT {re.escape(joints[1])}\b", f"JOINT {joints[0]}")
        if len(joints) > 1
        else t,
        "duplicate-names": t.replace(f"JOINT {joints[-1]}", f"JOINT {joints[-2]}") if len(joints) > 1 else t,
        "root-twice-nested": _sub(t, rf"JOINT {re.escape(joints[0])}\b", f"ROOT {joints[0]}") if joints else t,
        "no-motion": t.split("MOTION")[0],
        "no-hierarchy": "MOTION" + t.split("MOTION", 1)[1],
        "end-site-with-channels": re.sub(r"(End Site\s*\{\s*OFFSET[^\n]*\n)", r"\1CHANNELS 1 Xrotation\n", t, count=1),
        "offset-nan": _sub(t, r"OFFSET\s+\S+", "OFFSET nan"),
        "offset-short": _sub(t, r"OFFSET\s+(\S+)\s+(\S+)\s+(\S+)", r"OFFSET \1"),
        "deep-nesting": t.split("MOTION")[0].rstrip()
        + "".join(f"\nJOINT d{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation" for i in range(5000))
        + "\n}" * 5000
        + "\nMOTION"
        + t.split("MOTION", 1)[1],
        "many-joints": "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n"
        + "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}}\n" for i in range(6000))
        + "}\nMOTION\nFrames: 1\nFrame Time: 0.1\n"
        + " ".join(["0"] * 3 * 6001)
        + "\n",
        "text-after-motion": t + "\nthis is not a number\n",
    }
    return [Bad(k, src, v.encode(), s) for k, v in cases.items() if v != t]


BILLION_LAUGHS = b"""<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
 <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
 <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
 <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
 <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
 <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<MMM><Motion name="&lol9;"/></MMM>
"""


def mmm_mutations(path: Path) -> list[Bad]:
    t = path.read_text()
    src, s = str(path), "_mmm.xml"
    body = re.sub(r"^<\?xml[^>]*\?>\s*", "", t)
    ext = lambda decl, ref: (
        f'<?xml version="1.0"?>\n<!DOCTYPE MMM [ {decl} ]>\n'
        + body.replace("<MMM", '<MMM a="x"', 1).replace(">", f">{ref}", 1)
    )  # noqa: E731
    cases = {
        "xml-billion-laughs": BILLION_LAUGHS,
        "xml-billion-laughs-in-motion": (
            '<?xml version="1.0"?>\n'
            + BILLION_LAUGHS.decode().split("<MMM>")[0]
            + body.replace('name="', 'name="&lol9;', 1)
        ).encode(),
        "xml-external-file": ext('<!ENTITY xxe SYSTEM "file:///etc/passwd">', "&xxe;").encode(),
        "xml-external-http": ext('<!ENTITY xxe SYSTEM "http://127.0.0.1:9/x">', "&xxe;").encode(),
        "xml-external-dtd": (
            '<?xml version="1.0"?>\n<!DOCTYPE MMM SYSTEM "http://127.0.0.1:9/mmm.dtd">\n' + body
        ).encode(),
        "xml-parameter-entity": ext('<!ENTITY % p SYSTEM "file:///etc/passwd"> %p;', "").encode(),
        "xml-lowercase-doctype": ('<?xml version="1.0"?>\n<!doctype MMM [<!entity a "b">]>\n' + body).encode(),
        "xml-xinclude": body.replace("<MMM", '<MMM xmlns:xi="http://www.w3.org/2001/XInclude"', 1)
        .replace("</MMM>", '<xi:include href="file:///etc/passwd" parse="text"/></MMM>')
        .encode(),
        "xml-utf16": t.encode("utf-16"),
        "xml-unclosed": t[: len(t) // 2].encode(),
        "xml-no-motion": b"<MMM></MMM>",
        "xml-deep-nesting": b"<MMM>" + b"<a>" * 100000 + b"</a>" * 100000 + b"</MMM>",
        "xml-huge-attribute-count": b"<MMM><Motion " + b" ".join(b'a%d="1"' % i for i in range(20000)) + b"/></MMM>",
        "xml-timestep-nan": re.sub(r"<Timestep>[^<]*<", "<Timestep>nan<", t, count=3).encode(),
        "xml-timestep-same": re.sub(r"<Timestep>[^<]*<", "<Timestep>0<", t).encode(),
        "xml-timestep-decreasing": re.sub(r"<Timestep>[^<]*<", "<Timestep>-1<", t, count=5).encode(),
        "xml-joint-values-short": re.sub(r"<JointPosition>(\S+) [^<]*<", r"<JointPosition>\1<", t, count=2).encode(),
        "xml-joint-order-empty": re.sub(r"<JointOrder>.*?</JointOrder>", "<JointOrder/>", t, flags=re.S).encode(),
    }
    return [Bad(k, src, v, s) for k, v in cases.items() if v != t.encode()]


def csv_mutations(path: Path, rng: random.Random) -> list[Bad]:
    """Ragged rows (cells dropped or added), header damage, and NaN/inf cells."""
    t = path.read_text()
    lines = t.splitlines(keepends=True)
    src, s = str(path), suffix_of(path)
    n = len(lines)
    idx = [i for i in range(n) if lines[i].count(",") > 5]
    data_rows = idx[len(idx) // 3 :] or idx
    out = []
    if data_rows:
        k = rng.choice(data_rows)
        cells = lines[k].rstrip("\r\n").split(",")
        out.append(
            Bad(
                "csv-ragged-short",
                src,
                "".join(lines[:k] + [",".join(cells[: len(cells) // 2]) + "\n"] + lines[k + 1 :]).encode(),
                s,
            )
        )
        out.append(
            Bad(
                "csv-ragged-long",
                src,
                "".join(lines[:k] + [",".join(cells + ["1.0"] * 7) + "\n"] + lines[k + 1 :]).encode(),
                s,
            )
        )
        rag = [ln if i not in data_rows[::3] else ",".join(ln.split(",")[:-2]) + "\n" for i, ln in enumerate(lines)]
        out.append(Bad("csv-ragged-many", src, "".join(rag).encode(), s))
        out.append(
            Bad(
                "csv-cells-text",
                src,
                "".join(lines[:k] + [",".join(["abc"] * len(cells)) + "\n"] + lines[k + 1 :]).encode(),
                s,
            )
        )
        out.append(
            Bad(
                "csv-cells-nan",
                src,
                "".join(
                    lines[:k] + [",".join(cells[:2] + ["nan"] * (len(cells) - 2)) + "\n"] + lines[k + 1 :]
                ).encode(),
                s,
            )
        )
        out.append(
            Bad(
                "csv-cells-inf",
                src,
                "".join(
                    lines[:k] + [",".join(cells[:2] + ["inf"] * (len(cells) - 2)) + "\n"] + lines[k + 1 :]
                ).encode(),
                s,
            )
        )
        out.append(Bad("csv-quote-unclosed", src, "".join(lines[:k] + ['"' + lines[k]] + lines[k + 1 :]).encode(), s))
    if idx:
        h = idx[0]
        out.append(Bad("csv-header-dropped", src, "".join(lines[:h] + lines[h + 1 :]).encode(), s))
        out.append(Bad("csv-header-only", src, "".join(lines[: h + 1]).encode(), s))
        out.append(Bad("csv-semicolons", src, t.replace(",", ";").encode(), s))
    out.append(
        Bad(
            "csv-time-reversed",
            src,
            "".join(lines[: idx[0] + 1] + lines[idx[0] + 1 :][::-1]).encode() if idx else t.encode(),
            s,
        )
    )
    out.append(Bad("csv-one-huge-line", src, ("1," * 2_000_000 + "\n").encode(), s))
    return out


def ntu_mutations(path: Path) -> list[Bad]:
    lines = path.read_text().splitlines(keepends=True)
    src, s = str(path), ".skeleton"

    def with_line(k: int, v: str) -> bytes:
        return "".join(lines[:k] + [v + "\n"] + lines[k + 1 :]).encode()

    cases = {
        "ntu-frames-zero": with_line(0, "0"),
        "ntu-frames-negative": with_line(0, "-3"),
        "ntu-frames-huge": with_line(0, "1000000000000"),
        "ntu-frames-more-than-data": with_line(0, str(int(lines[0]) * 3)),
        "ntu-bodies-huge": with_line(1, "999999999"),
        "ntu-bodies-negative": with_line(1, "-1"),
        "ntu-joints-wrong": with_line(3, "24"),
        "ntu-joints-huge": with_line(3, "100000000000"),
        "ntu-joints-zero": with_line(3, "0"),
        "ntu-body-line-short": with_line(2, lines[2].split()[0]),
        "ntu-joint-line-short": with_line(4, " ".join(lines[4].split()[:3])),
        "ntu-joint-nan": with_line(4, " ".join(["nan"] * len(lines[4].split()))),
        "ntu-joint-inf": with_line(4, " ".join(["inf"] * len(lines[4].split()))),
        "ntu-text": with_line(4, "hello world"),
    }
    return [Bad(k, src, v, s) for k, v in cases.items()]


def c3d_mutations(path: Path, rng: random.Random) -> list[Bad]:
    """Header fields made absurd (points, frames, parameter block pointer), blocks damaged."""
    import struct

    d = bytearray(path.read_bytes())
    src, s = str(path), ".c3d"

    def patched(offset: int, fmt: str, *vals) -> bytes:
        b = bytearray(d)
        struct.pack_into(fmt, b, offset, *vals)
        return bytes(b)

    par = (d[0] - 1) * 512
    cases = {
        "c3d-points-huge": patched(2, "<H", 65535),
        "c3d-frames-huge": patched(6, "<HH", 1, 65535),
        "c3d-frames-reversed": patched(6, "<HH", 50, 3),
        "c3d-frames-zero": patched(6, "<HH", 0, 0),
        "c3d-param-pointer-beyond": patched(0, "<B", 200),
        "c3d-param-pointer-zero": patched(0, "<B", 0),
        "c3d-param-block-count-huge": patched(par + 2, "<B", 255),
        "c3d-processor-unknown": patched(par + 3, "<B", 99),
        "c3d-data-start-beyond": patched(16, "<H", 60000),
        "c3d-scale-nan": patched(12, "<f", float("nan")),
        "c3d-rate-zero": patched(20, "<f", 0.0),
        "c3d-rate-nan": patched(20, "<f", float("nan")),
        "c3d-header-only": bytes(d[:512]),
        "c3d-params-garbage": bytes(d[: par + 4]) + rng.randbytes(4096) + bytes(d[par + 4 + 4096 :]),
        "c3d-magic-only": bytes([2, 0x50]) + rng.randbytes(2000),
    }
    return [Bad(k, src, v, s) for k, v in cases.items()]


def _npy_bytes(shape: tuple, dtype: str = "<f4", data: bytes = b"") -> bytes:
    """An .npy file whose header declares `shape` and `dtype`, followed by `data` (need not fit)."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue() + data


def _pickled_npy() -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return buf.getvalue()


def npy_mutations(path: Path) -> list[Bad]:
    """A binary array file: headers claiming 10^9 frames or another shape, a pickled array."""
    src, s = str(path), ".npy"
    good = np.load(path, allow_pickle=False)
    body = good.tobytes()
    cases = {
        "npy-frames-huge": _npy_bytes((10**9,) + good.shape[1:], good.dtype.str, body),
        "npy-data-short": _npy_bytes((len(good) * 4,) + good.shape[1:], good.dtype.str, body),
        "npy-pickled": _pickled_npy(),
        "npy-dtype-text": _npy_bytes(good.shape, "<U8", body),
        "npy-header-garbage": path.read_bytes()[:10] + b"{'descr': ((((((((" + body,
    }
    return [Bad(k, src, v, s) for k, v in cases.items()]


def npz_mutations(path: Path, rng: random.Random) -> list[Bad]:
    """A zip of arrays: a damaged member, a member's header claiming 10^9 frames, a pickled member."""
    import io
    import zipfile

    src, s = str(path), ".npz"
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    first = (
        next(n for n in members if n in ("poses.npy", "global_orient.npy"))
        if any(n in members for n in ("poses.npy", "global_orient.npy"))
        else next(iter(members))
    )

    def zipped(replace: dict[str, bytes], drop: str | None = None) -> bytes:
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
            for n, b in {**members, **replace}.items():
                if n != drop:
                    z.writestr(n, b)
        return buf.getvalue()

    good = np.load(io.BytesIO(members[first]), allow_pickle=False)
    stored = bytearray(zipped({}))
    at = stored.find(members[first][:16]) + 200
    damaged = bytes(stored[:at]) + rng.randbytes(64) + bytes(stored[at + 64 :])
    cases = {
        "npz-member-frames-huge": zipped(
            {first: _npy_bytes((10**9,) + good.shape[1:], good.dtype.str, good.tobytes())}
        ),
        "npz-member-pickled": zipped({first: _pickled_npy()}),
        "npz-member-damaged": damaged,  # its CRC no longer matches
        "npz-member-missing": zipped({}, drop=first),
    }
    return [Bad(k, src, v, s) for k, v in cases.items()]


def all_bad_inputs(good: dict[str, list[Path]], seed: int = 0, n_trunc: int = 12) -> list[Bad]:
    """Every kind of bad input, from each good file (one or two per format keeps it quick)."""
    rng = random.Random(seed)
    out: list[Bad] = []
    for fmt, files in sorted(good.items()):
        for f in files:
            out += generic_mutations(f, rng, n_trunc)
            if fmt == "bvh":
                out += bvh_mutations(f)
            elif fmt == "mmm":
                out += mmm_mutations(f)
            elif fmt == "ntu":
                out += ntu_mutations(f)
            elif fmt == "c3d":
                out += c3d_mutations(f, rng)
            elif f.suffix.lower() == ".npy":
                out += npy_mutations(f)
            elif f.suffix.lower() == ".npz":
                out += npz_mutations(f, rng)
            elif f.suffix.lower() == ".csv":
                out += csv_mutations(f, rng)
    return out


def sidecars_of(path: Path) -> list[Path]:
    """Files beside a good file that belong to it (mapping, labels, KIT meta)."""
    stem = path.name[: -len(suffix_of(path))] if path.name.lower().endswith(suffix_of(path)) else path.stem
    return [p for p in path.parent.iterdir() if p != path and p.name.startswith(stem) and p.suffix == ".json"] + [
        p for p in (path.parent / "joints.json",) if p.is_file()
    ]


def materialise(bad: list[Bad], folder: Path) -> list[tuple[Bad, Path]]:
    """Write each bad input under its own name (with its source's sidecars, renamed to match, so
    the same adapter picks it up); returns (bad, path) in order."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, b in enumerate(bad):
        stem = f"bad{i:05d}_{re.sub(r'[^a-z0-9]+', '-', b.kind.lower())}"
        p = folder / f"{stem}{b.suffix}"
        p.write_bytes(b.data)
        if b.source:
            src = Path(b.source)
            src_stem = src.name[: -len(b.suffix)] if src.name.lower().endswith(b.suffix) else src.stem
            for side in sidecars_of(src):
                name = side.name if side.name == "joints.json" else stem + side.name[len(src_stem) :]
                if not (folder / name).exists():
                    shutil.copyfile(side, folder / name)
        out.append((b, p))
    return out


# --------------------------------------------------------------------------------- checking
def classify_one(path: str) -> dict:
    """Read every take of `path` with its adapter: "ok", "refused" (AdapterError naming the file)
    or "crash" (any other exception, or an AdapterError that does not name the file)."""
    from animgan.adapters.base import AdapterError, adapter_for

    p = Path(path)
    a = adapter_for(p)
    if a is None:
        return {"outcome": "no-adapter", "adapter": None}
    from animgan.ops import clips as clipops
    from animgan.ops.retarget import RetargetError
    from animgan.pipeline.rows import clips_to_table
    from animgan.schemas.shards import validate_table

    try:
        takes = list(a.read(p))
    except AdapterError as e:
        named = str(p) in str(e)
        return {
            "outcome": "refused" if named else "crash",
            "adapter": a.name,
            "error": str(e)[:300] + ("" if named else "  [message does not name the file]"),
        }
    except Exception as e:  # noqa: BLE001 - the point: anything but AdapterError is a bug
        return {
            "outcome": "crash",
            "adapter": a.name,
            "stage": "adapter",
            "error": f"{type(e).__name__}: {str(e)[:300]}",
        }
    # What the build does next (pipeline.ingest.process_input): these refusals are clean too.
    for t in takes:  # NaN marks an unobserved point; infinity, or a NaN time, means nothing
        if np.isinf(np.stack(list(t.points.values()))).any() or not np.isfinite(t.times).all():
            return {
                "outcome": "crash",
                "adapter": a.name,
                "stage": "adapter",
                "error": "adapter passed infinite points or non-finite times",
            }
    try:
        clips = [c for t in takes for c in clipops.take_to_clips(t)]
        problems = validate_table(clips_to_table(clips))
        if problems:
            return {"outcome": "refused", "adapter": a.name, "error": f"validation: {problems[0]}"}
        return {"outcome": "ok", "adapter": a.name, "error": None, "takes": len(takes), "clips": len(clips)}
    except (clipops.ClipError, RetargetError) as e:
        return {"outcome": "refused", "adapter": a.name, "error": f"pipeline: {e}"}
    except Exception as e:  # noqa: BLE001 - a bug after the adapter (retargeting, clips, rows)
        return {
            "outcome": "crash",
            "adapter": a.name,
            "stage": "pipeline",
            "error": f"{type(e).__name__}: {str(e)[:300]}",
        }


def _child_main(paths: list[str], timeout_s: int) -> None:
    """In the checker child: a memory cap, one alarm per file, one JSON line per file."""
    import resource
    import signal
    import tracemalloc
    import warnings

    warnings.simplefilter("ignore")
    soft = int(os.environ.get("ROBUSTNESS_MEMORY_CAP", MEMORY_CAP_BYTES))
    resource.setrlimit(resource.RLIMIT_AS, (soft, resource.getrlimit(resource.RLIMIT_AS)[1]))

    class Hang(Exception):
        pass

    def on_alarm(*_):
        raise Hang()

    signal.signal(signal.SIGALRM, on_alarm)
    import animgan.adapters  # noqa: F401  (import cost outside the per-file alarm)

    for p in paths:
        print(json.dumps({"path": p, "start": True}), flush=True)
        tracemalloc.start()
        signal.alarm(timeout_s)
        try:
            r = classify_one(p)
        except Hang:
            r = {"outcome": "hang", "error": f"no answer in {timeout_s} s"}
        except MemoryError:
            r = {"outcome": "crash", "error": "MemoryError (unbounded allocation)"}
        finally:
            signal.alarm(0)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        r.update(path=p, peak_mb=round(peak / 2**20, 1))
        print(json.dumps(r), flush=True)


def check_files(paths: list[Path], timeout_s: int = CHECK_TIMEOUT_S) -> list[dict]:
    """Classify each file in a child process.  A child that dies (segfault, abort) marks the file it
    was on as a crash; one silent for `timeout_s` (a loop inside native code, which SIGALRM cannot
    interrupt) is killed and the file marked as a hang; the rest go to a fresh child."""
    import selectors

    todo = [str(p) for p in paths]
    results: dict[str, dict] = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    while todo:
        proc = subprocess.Popen(
            [sys.executable, str(HERE), "--child", str(timeout_s), *todo],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        current, hung = None, False
        while True:
            # the first file also waits for the child's imports
            ready = sel.select(timeout=timeout_s + (60 if not results else 10))
            if not ready:
                hung = True
                proc.kill()
                break
            line = proc.stdout.readline()
            if not line:
                break
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            if r.get("start"):
                current = r["path"]
            else:
                results[r["path"]] = r
                current = None
        proc.wait()
        err = proc.stderr.read()[-300:]
        sel.close()
        if current is not None:  # the child died or stalled inside this file
            results[current] = {
                "path": current,
                "outcome": "hang" if hung else "crash",
                "error": f"no answer in {timeout_s} s (native code)"
                if hung
                else f"checker process died (exit {proc.returncode}): {err}",
            }
        elif proc.returncode != 0 and len(results) < len(paths):
            raise RuntimeError(f"checker failed: {err}")
        todo = [p for p in todo if p not in results]
    return [results[str(p)] for p in paths]


def summarise(pairs: list[tuple[Bad, Path]], results: list[dict]) -> dict[str, dict[str, int]]:
    """kind -> outcome -> count."""
    table: dict[str, dict[str, int]] = {}
    for (b, _), r in zip(pairs, results):
        row = table.setdefault(b.kind, {})
        row[r["outcome"]] = row.get(r["outcome"], 0) + 1
    return table


if __name__ == "__main__" and len(sys.argv) > 2 and sys.argv[1] == "--child":
    _child_main(sys.argv[3:], int(sys.argv[2]))


# ------------------------------------------------------------------------------ in-process
class Hang(Exception):
    """A parser did not answer within its alarm."""


class alarm:
    """`with alarm(s):` raises Hang after s seconds (SIGALRM; main thread, POSIX)."""

    def __init__(self, seconds: int):
        self.seconds = seconds

    def __enter__(self):
        import signal

        def on_alarm(*_):
            raise Hang(f"no answer in {self.seconds} s")

        self.old = signal.signal(signal.SIGALRM, on_alarm)
        signal.alarm(self.seconds)
        return self

    def __exit__(self, *exc):
        import signal

        signal.alarm(0)
        signal.signal(signal.SIGALRM, self.old)
        return False


def mutate(data: bytes, edits: list[tuple[int, int, int, bytes]]) -> bytes:
    """Apply (op, position, length, bytes) edits: 0 flips a byte, 1 deletes, 2 inserts, 3 overwrites."""
    b = bytearray(data)
    for op, pos, n, ins in edits:
        if not b:
            b += ins
            continue
        pos %= len(b)
        if op == 0:
            b[pos] ^= 1 << (n % 8)
        elif op == 1:
            del b[pos : pos + 1 + n]
        elif op == 2:
            b[pos:pos] = ins
        else:
            b[pos : pos + len(ins)] = ins
    return bytes(b)
