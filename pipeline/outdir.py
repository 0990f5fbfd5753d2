"""A build's output folder (OUT): whose it is, and how a new generation of the data set replaces
the old without a reader ever seeing a mix.

**Ownership.**  OUT is ours alone: a build writes only into a folder that does not exist or is
empty, one it built before (its marker `OUT/.animgan-out.json`), or one named with
`allow_foreign` (`--allow-nonempty-out`), whose files at that moment are recorded as foreign and
never written or deleted.  OUT inside or equal to an input root, and an input inside OUT, are
refused (the build would read its own files or write into the user's data).  Everything the
build writes lies under these names only: the marker, `.lock`, `.parts/` (the build's cache),
`.generations/`, `CURRENT` and `README.md` (the Hugging Face card: written only while it is the
one this build wrote last, by SHA-256).

**Generations** (schemas.manifest.snapshot reads them).  A build (ingest and stages, under OUT's
lock) works in `.generations/staging/`, made of hard links to the current generation's files, so
every unchanged file costs nothing and every write (temporary + rename, core.files) replaces a
link without touching the published file.  Publishing renames staging to the next id, writes its
inventory, then replaces CURRENT in one rename: a reader resolves OUT to the old generation or the
new one, and the folder it resolved is never changed.  A killed build leaves staging behind and
the next build goes on in it (every file there is whole).  An old generation is removed by a
later build only once it has been replaced for RETAIN_S seconds and is not the previous one, and
only the files its inventory lists: a reader may stay on the generation it resolved for at least
that long.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from animgan.core.files import atomic_write_json, atomic_write_text, fsync_dir, sha256_file
from animgan.pipeline import outlock
from animgan.pipeline.outlock import OutUnusable
from animgan.pipeline.parts import PARTS
from animgan.schemas import manifest as mf

MARKER = ".animgan-out.json"
STAGING = "staging"
INVENTORY = ".inventory.json"
README = "README.md"
RETAIN_S = 600.0  # how long a replaced generation stays for readers on it (the previous one: until the next build)
OURS = (MARKER, outlock.LOCK, PARTS, mf.GENERATIONS, mf.CURRENT, README)
_LEGACY = {"manifest.json", "report.json", "shards", "README.md", "stages.json", "card", "embedding", "augmented"}


def _inside(child: str, parent: str) -> bool:
    return child == parent or child.startswith(parent.rstrip(os.sep) + os.sep)


def check_roots(out: Path, roots: Iterable[str | Path]) -> None:
    """Refuse OUT equal to or inside an input root, and an input inside OUT (real paths, so a
    link does not hide it)."""
    o = os.path.realpath(out)
    for r in roots:
        rp = os.path.realpath(r)
        if _inside(o, rp):
            raise OutUnusable(
                f"{out}: the output folder is {'the input' if o == rp else 'inside the input'} {r}; "
                "the build would read its own files: choose an output folder outside the inputs"
            )
        if _inside(rp, o):
            raise OutUnusable(
                f"{r}: the input is inside the output folder {out}; move it out, or choose another output folder"
            )


def read_marker(out: Path) -> dict | None:
    """OUT's marker, None when it has none; OutUnusable when one is there but damaged."""
    path = Path(out) / MARKER
    try:
        rec = json.loads(path.read_bytes()[: 1 << 20])
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise OutUnusable(f"{path}: animgan's marker is unreadable ({e}); remove the folder and rebuild") from None
    if not isinstance(rec, dict) or rec.get("animgan") != "build output":
        raise OutUnusable(f"{path}: not animgan's marker; this folder was not made by animgan build")
    return rec


def _shown(entries: list[str]) -> str:
    """The first few names of a folder's entries, for a refusal."""
    return ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")


def _write_marker(out: Path, rec: dict) -> None:
    atomic_write_json(Path(out) / MARKER, rec)


def claim(out: Path, roots: Iterable[str | Path] = (), allow_foreign: bool = False) -> dict:
    """Make OUT a build's folder, or say in one line (OutUnusable: exit 2) why it cannot be one.
    Returns its marker.  Nothing in OUT is changed when it is refused."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutUnusable(f"{out}: exists and is not a folder; the build writes a folder there")
    check_roots(out, roots)
    for above in Path(os.path.realpath(out)).parents:
        if (above / MARKER).is_file():
            raise OutUnusable(
                f"{out}: inside the build folder {above}, whose files are that build's own; "
                "choose an output folder outside it"
            )
    marker = read_marker(out) if out.is_dir() else None
    if marker is None:
        entries = sorted(os.listdir(out)) if out.is_dir() else []
        if entries:
            if set(entries) & _LEGACY and (out / PARTS).is_dir():
                raise OutUnusable(
                    f"{out}: built by an older animgan (no {MARKER}); remove the folder and rebuild, "
                    "or build into a new one"
                )
            clash = [e for e in entries if e in OURS and e != README]
            if not allow_foreign or clash:
                raise OutUnusable(
                    f"{out}: holds files animgan did not write ({_shown(entries)}); choose an empty or new folder"
                    + (
                        f" ({', '.join(clash)} would clash with the build's own)"
                        if clash
                        else ", or pass --allow-nonempty-out to add the build beside them (they are never changed)"
                    )
                )
    outlock.prepare(out)  # created, and writable
    if marker is None:
        marker = {"animgan": "build output", "layout": 1, "foreign": entries, "readme_sha256": None, "generations": {}}
        _write_marker(out, marker)
    return marker


def _copy_generation(src: Path, dest: Path) -> None:
    """dest: hard links to the files src's inventory lists (copies where the file system has no
    hard links)."""
    inv = _inventory(src)
    for rel in inv:
        s, d = src / rel, dest / rel
        d.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(s, d)
        except FileNotFoundError:
            continue
        except OSError:
            shutil.copy2(s, d)


def _inventory(gen: Path) -> dict[str, int]:
    try:
        rec = json.loads((gen / INVENTORY).read_text())
        files = rec.get("files") if isinstance(rec, dict) else None
        return {k: v for k, v in files.items() if isinstance(k, str) and ".." not in Path(k).parts} if files else {}
    except (OSError, ValueError, AttributeError):
        return {}


def _link_parts(stage: Path) -> None:
    """staging/.parts -> OUT/.parts: the build's code finds its cache beside the data it writes."""
    link = stage / PARTS
    if not link.is_symlink():
        link.symlink_to(Path("..") / ".." / PARTS, target_is_directory=True)


def begin(out: Path) -> Path:
    """The staging generation to write in (the caller holds OUT's lock): the one a killed build
    left, else a new one linked to the current generation."""
    out = Path(out)
    gens = out / mf.GENERATIONS
    gens.mkdir(exist_ok=True)
    (out / PARTS).mkdir(exist_ok=True)
    stage = gens / STAGING
    if not stage.is_dir():
        tmp = gens / f".{STAGING}.{os.getpid()}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        current = mf.snapshot(out)
        if current != out:
            _copy_generation(current, tmp)
        os.rename(tmp, stage)
    _link_parts(stage)
    return stage


def _next_id(out: Path, marker: dict) -> str:
    seen = [
        int(n[1:])
        for n in [*os.listdir(out / mf.GENERATIONS), *marker.get("generations", {})]
        if mf.GENERATION_NAME.fullmatch(n)
    ]
    return f"g{max(seen, default=0) + 1:06d}"


def _files(folder: Path) -> dict[str, int]:
    found = {}
    for dirpath, _dirs, names in os.walk(folder):
        for n in names:
            p = Path(dirpath) / n
            if p.is_file() and not p.is_symlink() and n != INVENTORY:
                found[str(p.relative_to(folder))] = p.stat().st_size
    return found


def publish(out: Path, stage: Path) -> str:
    """Make `stage` the generation readers get; returns its id.  Then the root card and the
    pruning of old generations."""
    out = Path(out)
    marker = read_marker(out) or {}
    (stage / PARTS).unlink(missing_ok=True)
    for tmp in stage.rglob(".*.tmp"):  # a write cut short by a kill in an earlier try
        tmp.unlink(missing_ok=True)
    gid = _next_id(out, marker)
    atomic_write_json(stage / INVENTORY, {"generation": gid, "files": _files(stage)})
    final = out / mf.GENERATIONS / gid
    os.rename(stage, final)
    fsync_dir(out / mf.GENERATIONS)
    now = round(time.time(), 3)
    gens = marker.setdefault("generations", {})
    previous = mf.generation(out)
    if previous and previous in gens:
        gens[previous]["replaced"] = now
    gens[gid] = {"published": now}
    marker["readme_sha256"] = _write_card(out, final, marker)
    _write_marker(out, marker)  # before CURRENT: a generation CURRENT names is always in the marker
    atomic_write_text(out / mf.CURRENT, f"{mf.GENERATIONS}/{gid}\n")
    prune(out)
    return gid


def _write_card(out: Path, gen: Path, marker: dict) -> str | None:
    """OUT/README.md naming the new generation's files, unless the README there is not the one
    this build wrote last (a user's own, or edited since): that one is left alone."""
    from animgan.pipeline import hub

    path = out / README
    ours = marker.get("readme_sha256")
    if path.exists() and (not path.is_file() or path.is_symlink() or sha256_file(path) != ours):
        return ours  # not ours: never overwritten (load_dataset(OUT/.generations/<id>) reads the generation's own)
    text = hub.readme_text(gen, prefix=f"{mf.GENERATIONS}/{gen.name}/")
    atomic_write_text(path, text)
    return sha256_file(path)


def prune(out: Path, now: float | None = None) -> list[str]:
    """Remove generations replaced more than RETAIN_S ago, except the current and the previous
    one, deleting only the files each one's inventory lists (anything else is left, with its
    folder).  Returns the ids removed."""
    out = Path(out)
    marker = read_marker(out) or {}
    gens = marker.setdefault("generations", {})
    current = mf.generation(out)
    now = time.time() if now is None else now
    for name in os.listdir(out / mf.GENERATIONS):  # published, then killed before the marker said so
        if mf.GENERATION_NAME.fullmatch(name) and name not in gens:
            gens[name] = {"replaced": now}
    replaced = sorted(((rec.get("replaced", now), gid) for gid, rec in gens.items() if gid != current), reverse=True)
    removed = []
    for k, (when, gid) in enumerate(replaced):
        if k == 0 or now - when < RETAIN_S:
            continue  # the previous generation, or one a reader may still be on
        folder = out / mf.GENERATIONS / gid
        for rel in _inventory(folder):
            (folder / rel).unlink(missing_ok=True)
        (folder / INVENTORY).unlink(missing_ok=True)
        for dirpath, _, _ in sorted(os.walk(folder), key=lambda w: -len(w[0])):
            try:
                os.rmdir(dirpath)
            except OSError:
                pass  # holds a file the inventory does not list: not ours to delete
        gens.pop(gid, None)
        removed.append(gid)
    if removed:
        _write_marker(out, marker)
    return removed


@contextmanager
def updating(out: Path) -> Iterator[Path]:
    """A staging generation for the block, published when it ends without an exception (the
    caller holds OUT's lock).  On an exception the staging folder stays for the rerun."""
    stage = begin(out)
    yield stage
    publish(out, stage)


def is_build_folder(out: Path) -> bool:
    """Whether `out` is a build's root (its marker), as opposed to one generation's folder."""
    return (Path(out) / MARKER).is_file()


def claim_results(folder: Path, kind: str) -> Path:
    """A folder a command writes its results into (`generate -o`, `evaluate -o`): new or empty,
    or one this kind of command wrote before (its marker `.animgan-<kind>.json`); one holding
    anything else is refused (OutUnusable) before anything is written, so no file of the user's
    is ever replaced."""
    folder = Path(folder)
    marker = folder / f".animgan-{kind}.json"
    if folder.exists() and not folder.is_dir():
        raise OutUnusable(f"{folder}: exists and is not a folder; `{kind}` writes a folder there")
    if folder.is_dir() and not marker.is_file():
        entries = sorted(os.listdir(folder))
        if entries:
            raise OutUnusable(
                f"{folder}: holds files animgan {kind} did not write ({_shown(entries)}); choose an empty or new folder"
            )
    outlock.prepare(folder)
    if not marker.is_file():
        atomic_write_json(marker, {"animgan": f"{kind} output"})
    return folder
