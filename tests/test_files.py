"""core.files: an atomic write leaves the old file or the new one, and never a temporary."""

from __future__ import annotations

import errno
import hashlib
import os

import pytest

from animgan.core import files


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_writes_leave_no_temporary(tmp_path):
    files.atomic_write_bytes(tmp_path / "a.bin", b"\x00\x01")
    files.atomic_write_text(tmp_path / "b.txt", "héllo\n")
    files.atomic_write_json(tmp_path / "c.json", {"k": [1, 2]})
    with files.atomic_open(tmp_path / "d.bin") as f:
        f.write(b"streamed")
    with files.atomic_path(tmp_path / "e.gif", suffix=".gif") as tmp:
        assert tmp.name.endswith(".tmp.gif") and tmp.parent == tmp_path
        tmp.write_bytes(b"GIF89a")
    assert (tmp_path / "a.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "b.txt").read_bytes() == "héllo\n".encode()
    assert (tmp_path / "c.json").read_text() == '{\n  "k": [\n    1,\n    2\n  ]\n}\n'
    assert (tmp_path / "d.bin").read_bytes() == b"streamed"
    assert (tmp_path / "e.gif").read_bytes() == b"GIF89a"
    assert leftovers(tmp_path) == []


def test_unserialisable_json_keeps_the_old_file(tmp_path):
    p = tmp_path / "m.json"
    files.atomic_write_json(p, {"v": 1})
    with pytest.raises(TypeError):
        files.atomic_write_json(p, {"v": object()})
    assert p.read_text() == '{\n  "v": 1\n}\n'
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("how", ["bytes", "open", "path"])
def test_failed_rename_keeps_the_old_file_and_names_it(tmp_path, monkeypatch, how):
    p = tmp_path / "x.bin"
    p.write_bytes(b"old")

    def refuse(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files.os, "replace", refuse)
    with pytest.raises(OSError) as e:
        if how == "bytes":
            files.atomic_write_bytes(p, b"new")
        elif how == "open":
            with files.atomic_open(p) as f:
                f.write(b"new")
        else:
            with files.atomic_path(p) as tmp:
                tmp.write_bytes(b"new")
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(p)
    assert p.read_bytes() == b"old"
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("exc", [KeyboardInterrupt, ValueError])
def test_interrupted_writer_keeps_the_old_file(tmp_path, exc):
    p = tmp_path / "x.npz"
    p.write_bytes(b"old")
    with pytest.raises(exc):
        with files.atomic_open(p) as f:
            f.write(b"half")
            raise exc()
    with pytest.raises(exc):
        with files.atomic_path(p, suffix=".npz") as tmp:
            tmp.write_bytes(b"half")
            raise exc()
    assert p.read_bytes() == b"old"
    assert leftovers(tmp_path) == []


def test_a_rename_is_made_durable_and_a_folder_fsync_failure_is_ignored(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(os.path.isdir(f"/proc/self/fd/{fd}") if os.path.isdir("/proc/self/fd") else None)
        if synced[-1]:
            raise OSError(errno.EINVAL, "folder fsync not supported")
        real(fd)

    monkeypatch.setattr(files.os, "fsync", fsync)
    files.atomic_write_bytes(tmp_path / "x", b"data")
    assert (tmp_path / "x").read_bytes() == b"data"
    if os.name == "posix" and os.path.isdir("/proc/self/fd"):
        assert synced == [False, True]  # the file, then its folder


def test_an_unsynced_write_is_still_all_or_nothing(tmp_path, monkeypatch):
    """sync=False (a cache checked by content: a build's parts) skips both fsyncs, not the rename."""
    synced = []
    monkeypatch.setattr(files.os, "fsync", synced.append)
    p = tmp_path / "x.part"
    p.write_bytes(b"old")
    files.atomic_write_bytes(p, b"new", sync=False)
    with files.atomic_open(tmp_path / "y.part", sync=False) as f:
        f.write(b"streamed")
    assert synced == [] and p.read_bytes() == b"new" and (tmp_path / "y.part").read_bytes() == b"streamed"
    with pytest.raises(KeyboardInterrupt):
        with files.atomic_open(p, sync=False) as f:
            f.write(b"half")
            raise KeyboardInterrupt()
    assert p.read_bytes() == b"new" and leftovers(tmp_path) == []


def test_tmp_name_and_hash(tmp_path):
    long = tmp_path / ("n" * 250)
    assert len(files.tmp_name(long).name) < 40 and files.tmp_name(long).parent == tmp_path
    assert files.tmp_name(tmp_path / "m.json").name == f".m.json.{os.getpid()}.tmp"
    data = os.urandom(3 * (1 << 20) + 17)
    (tmp_path / "big").write_bytes(data)
    assert files.sha256_file(tmp_path / "big") == hashlib.sha256(data).hexdigest()
    st = os.stat(tmp_path / "big")
    assert files.file_version(st) == (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def test_only_write_modes(tmp_path):
    with pytest.raises(ValueError):
        with files.atomic_open(tmp_path / "x", "ab"):
            pass
