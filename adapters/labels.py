"""Labels of a take from its file name and the files beside it, shared by the adapters whose
formats carry none: animgan's `.labels.json` sidecar, the Bandai-Namco and Xia name rules, CMU
subject_trial names with the CMU description tables (`*CMU*data*.csv`)."""

from __future__ import annotations

import functools
import re
from pathlib import Path

from animgan.adapters.base import label_provenance, read_sidecar_json, sidecar_warning
from animgan.core.files import file_version
from animgan.core.motion import Provenance

CMU_STEM = re.compile(r"(?:cmu_|npybvh_example_cmu|pybvh_cmu_)?(\d{1,3})_(\d{1,3})(?:_.*)?$")


def label_files(path: Path) -> list[Path]:
    """The files beside `path` that labels_for may read, present or not (the build hashes them
    with the take, so an edited sidecar or description table relabels it)."""
    files = [path.with_suffix(".json"), path.with_suffix(".labels.json")]
    if CMU_STEM.match(path.stem):
        files += sorted(path.parent.glob("*CMU*data*.csv"))
    return files


def labels_for(path: Path) -> dict:
    """Labels and metadata from the file name and the files beside it.  A sidecar that cannot be
    used costs only its labels: its problem is in "warnings" (the adapter hands them on with the
    take, for report.json)."""
    stem = path.stem
    out: dict = {
        "dataset": path.parent.name or "bvh",
        "label": None,
        "style": None,
        "subject": None,
        "text": [],
        "tags": [],
        "meta": {},
        "warnings": [],
    }
    m = re.match(r"dataset-(\d+)_(.+?)_(.+)_(\d{3})$", stem)
    if m:  # Bandai-Namco: dataset-<n>_<content>_<style>_<take>
        out.update(dataset=f"bandai-namco-{m.group(1)}", label=m.group(2), style=m.group(3))
        out["meta"]["take"] = m.group(4)
        ids, problem = read_sidecar_json(path.with_suffix(".json"), limit=65535)
        if problem is not None:
            out["tags"].append("bad-sidecar-json")
            out["warnings"].append(problem)
        elif isinstance(ids, dict):
            out["meta"]["label_ids"] = {k: v for k, v in ids.items() if isinstance(v, (int, str))}
        return out
    styles = ("angry", "childlike", "depressed", "neutral", "old", "proud", "sexy", "strutting")
    m = re.match(rf"(?:xia_)?({'|'.join(styles)})_(\d+)_(\d+)$", stem)
    if m:  # Xia et al. 2015 style set: <style>_<motion>_<take>
        out.update(dataset="xia", label=None, style=m.group(1))
        out["meta"]["xia_motion"] = m.group(2)
        return out
    m = CMU_STEM.match(stem)
    if m:  # CMU subject_trial
        subject, trial = int(m.group(1)), int(m.group(2))
        out.update(dataset="cmu", subject=str(subject))
        desc = _cmu_descriptions(path.parent).get((subject, trial))
        if desc:
            out["label"] = desc
            out["text"] = [desc]
        return out
    side = path.with_suffix(".labels.json")  # animgan's own sidecar: {"label", "style", "subject"}
    meta, problem = read_sidecar_json(side, limit=65535)
    if problem is None and meta is not None and not isinstance(meta, dict):
        problem = sidecar_warning(side, "not a JSON object")
    if problem is not None:
        out["warnings"].append(problem)
    if isinstance(meta, dict):
        # a user's sidecar names its own data set (else the folder does); the sample writers name theirs
        out.update(**{k: str(meta[k]) for k in ("dataset", "label", "style", "subject") if meta.get(k) is not None})
        if meta.get("rig") is not None:
            out["meta"]["sample_rig"] = str(meta["rig"])
        if isinstance(meta.get("take"), str) and meta["take"]:
            out["meta"]["take_id"] = meta["take"]  # the take across files and formats (splits)
        return out
    out["label"] = stem
    return out


def cmu_description(folders: list[Path], subject: int, trial: int) -> str | None:
    """The CMU trial description from the first `*CMU*data*.csv` table in `folders` that has it."""
    for folder in folders:
        desc = _cmu_descriptions(folder).get((subject, trial))
        if desc:
            return desc
    return None


def cmu_tables(folders: list[Path]) -> list[Path]:
    """The CMU description tables in `folders` (companions of a take they may label)."""
    return [f for folder in folders for f in sorted(folder.glob("*CMU*data*.csv"))]


def _cmu_descriptions(folder: Path) -> dict[tuple[int, int], str]:
    """(subject, trial) -> description, from the CMU table(s) in `folder`."""
    table: dict[tuple[int, int], str] = {}
    for csv_path in sorted(folder.glob("*CMU*data*.csv")):
        try:
            st = csv_path.stat()
        except OSError:
            continue
        if st.st_size <= 50_000_000:
            table.update(_cmu_table(str(csv_path), file_version(st)))
    return table


@functools.lru_cache(maxsize=8)
def _cmu_table(csv_path: str, version: tuple[int, ...]) -> dict[tuple[int, int], str]:
    """One description table, read once per build (keyed by size and mtime, so an edited table
    is read again): reading it for every take cost 13 ms a file on a CMU folder (profiled)."""
    import csv

    table = {}
    try:
        with open(csv_path, newline="", encoding="utf-8", errors="replace") as f:
            for row in csv.DictReader(f):
                try:
                    table[(int(row["Subject"]), int(row["Trial #"]))] = row["Motion Description"].strip()
                except (KeyError, ValueError, TypeError, AttributeError):
                    continue
    except (OSError, csv.Error):  # a damaged description table costs the labels, not the take
        return {}
    return table


def provenance(source: str, path: Path, sha256: str, labels: dict, meta: dict, **fields) -> Provenance:
    """A take's provenance: the adapter `source`, the file and its content hash, the data set and
    labels `labels_for(path)` found, and `meta` (the adapter's own facts) after the labels' meta;
    `fields` set the rest (track, group_id) or override one (a subject the file itself names)."""
    found = {"dataset": labels["dataset"], **label_provenance(labels)}
    return Provenance(
        source=source,
        source_path=str(path),
        source_sha256=sha256,
        **{**found, **fields},
        meta={**labels["meta"], **meta},
    )
