"""OpenPose frame files and st-gcn Kinetics-skeleton JSON parsed: frame groups, sniffing, keypoint arrays.

An OpenPose clip is a folder of frame files, grouped by folder and by name with the frame number
(the last run of digits) taken out; `sniff` claims only the first frame file of each group.  Both
layouts come out as COCO-18 people per frame (x, y in pixels, confidence); anything malformed is
an `AdapterError`.  Read by `animgan.adapters.openpose` (docs/formats.md#openpose).
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path

import numpy as np

from animgan.adapters.base import AdapterError, is_file, read_head, read_text
from animgan.core import jsonsafe
from animgan.ops.pose2d import BODY25_TO_COCO18, N_KP

KINETICS_SIZE = (340, 256)
SNIFF_BYTES = 4096
LAYOUTS = {75: "BODY_25", 54: "COCO-18"}
_DIGITS = re.compile(r"(\d+)(?!.*\d)")


def frame_key(path: Path) -> tuple[str, int | None]:
    """(group name, frame number): the stem with its last run of digits taken out."""
    m = _DIGITS.search(path.stem)
    if m is None:
        return path.stem, None
    return path.stem[: m.start()] + "#" + path.stem[m.end() :], int(m.group(1))


@functools.lru_cache(maxsize=64)
def _groups(folder: str, stamp: int) -> dict[str, tuple[Path, ...]]:
    """Frame-file groups of a folder, each sorted by frame number (cached per folder state:
    the build sniffs every file, and listing a 10k-frame folder for each would be quadratic)."""
    out: dict[str, list[tuple[int, str, Path]]] = {}
    for entry in os.scandir(folder):
        if entry.is_file() and entry.name.lower().endswith(".json") and not entry.name.startswith("."):
            p = Path(entry.path)
            key, num = frame_key(p)
            out.setdefault(key, []).append((-1 if num is None else num, p.name, p))
    return {k: tuple(p for _, _, p in sorted(v)) for k, v in out.items()}


def frame_group(path: Path) -> tuple[Path, ...]:
    folder = path.parent
    return _groups(str(folder), folder.stat().st_mtime_ns)[frame_key(path)[0]]


def _head(path: Path) -> str:
    return read_head(path, SNIFF_BYTES).decode("utf-8", "replace")


def content_kind(path: Path) -> str | None:
    """'openpose', 'kinetics' or None, from the first few KB."""
    head = _head(path).lstrip("\ufeff \t\r\n")
    if not head.startswith("{"):
        return None
    if '"people"' in head:
        return "openpose"
    if '"data"' in head and ('"skeleton"' in head or '"frame_index"' in head):
        return "kinetics"
    return None


def sniff(path: Path) -> bool:
    kind = content_kind(path)
    if kind == "kinetics":
        return True
    return kind == "openpose" and frame_group(path)[0] == path


# ------------------------------------------------------------------------------ parsing
def load_json(path: Path) -> object:
    """One frame file (or Kinetics JSON) within core.jsonsafe's bounds; NaN / Infinity literals,
    not JSON, are refused rather than read."""
    try:
        return jsonsafe.loads(read_text(path), finite=True)
    except jsonsafe.BadJSON as e:
        raise AdapterError(path, str(e)) from None


def _numbers(values: object, path: Path, what: str) -> np.ndarray:
    if not isinstance(values, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise AdapterError(path, f"{what} is not a list of numbers")
    a = np.asarray(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise AdapterError(path, f"{what} holds non-finite values")
    return a


def parse_openpose_frame(path: Path) -> tuple[np.ndarray, str | None]:
    """One OpenPose frame file -> (people (K, 18, 3) COCO-18 x, y, confidence; layout name)."""
    doc = load_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("people"), list):
        raise AdapterError(path, 'not an OpenPose keypoint file (no "people" list)')
    people, layout = [], None
    for i, person in enumerate(doc["people"]):
        if not isinstance(person, dict):
            raise AdapterError(path, f"people[{i}] is not an object")
        kp = _numbers(person.get("pose_keypoints_2d", []), path, f"people[{i}].pose_keypoints_2d")
        if kp.size == 0:
            continue
        if kp.size not in LAYOUTS:
            raise AdapterError(
                path, f"people[{i}].pose_keypoints_2d has {kp.size} values: not BODY_25 (75) or COCO-18 (54)"
            )
        layout = LAYOUTS[kp.size]
        kp = kp.reshape(-1, 3)
        people.append(kp[list(BODY25_TO_COCO18)] if kp.shape[0] == 25 else kp)
    return (np.stack(people) if people else np.zeros((0, N_KP, 3))), layout


def parse_kinetics(path: Path, doc: object) -> tuple[np.ndarray, list[np.ndarray], dict]:
    """st-gcn Kinetics JSON -> (frame indices, people per frame (K, 18, 3) in pixels, labels)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("data"), list):
        raise AdapterError(path, 'not a Kinetics-skeleton file (no "data" list)')
    w, h = KINETICS_SIZE
    idx, frames = [], []
    for i, fr in enumerate(doc["data"]):
        if (
            not isinstance(fr, dict)
            or not isinstance(fr.get("frame_index"), int)
            or not isinstance(fr.get("skeleton"), list)
        ):
            raise AdapterError(path, f"data[{i}] lacks an integer frame_index and a skeleton list")
        people = []
        for j, sk_ in enumerate(fr["skeleton"]):
            what = f"data[{i}].skeleton[{j}]"
            if not isinstance(sk_, dict):
                raise AdapterError(path, f"{what} is not an object")
            pose = _numbers(sk_.get("pose"), path, what + ".pose")
            score = _numbers(sk_.get("score"), path, what + ".score")
            if pose.size != 2 * N_KP or score.size != N_KP:
                raise AdapterError(
                    path,
                    f"{what} has {pose.size} pose and {score.size} score values, COCO-18 needs {2 * N_KP} and {N_KP}",
                )
            xy = pose.reshape(N_KP, 2) * (w, h)
            people.append(np.concatenate([xy, score[:, None]], axis=1))
        idx.append(fr["frame_index"])
        frames.append(np.stack(people) if people else np.zeros((0, N_KP, 3)))
    if not idx:
        raise AdapterError(path, 'no frames in "data"')
    order = np.argsort(idx, kind="stable")
    idx_a = np.asarray(idx)[order]
    if np.any(np.diff(idx_a) == 0):
        raise AdapterError(path, "repeated frame_index")
    labels: dict = {}
    if isinstance(doc.get("label"), str):
        labels["label"] = doc["label"]
    elif isinstance(doc.get("label_index"), int):
        names = path.with_name("kinetics_skeleton_label_name.txt")
        if is_file(names):
            lines = names.read_text().splitlines()
            if 0 <= doc["label_index"] < len(lines):
                labels["label"] = lines[doc["label_index"]].strip()
    if isinstance(doc.get("label_index"), int):
        labels["label_index"] = doc["label_index"]
    return idx_a, [frames[k] for k in order], labels
