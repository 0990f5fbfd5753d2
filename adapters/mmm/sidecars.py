"""The KIT-ML files beside an MMM motion: `<stem>_annotations.json` (texts) and `<stem>_meta.json`
(metadata), read leniently into labels and tags: a damaged one costs its labels (a tag, and a
warning naming it), never the take."""

from __future__ import annotations

from pathlib import Path

from animgan.adapters.base import is_file, read_sidecar_json

MAX_SIDECAR_BYTES = 4 * 1024**2


def _stem(path: Path) -> str:
    name = path.name
    return name[: -len("_mmm.xml")] if name.lower().endswith("_mmm.xml") else path.stem


def _sidecar_json(path: Path, tags: list[str], warnings: list[str], what: str):
    doc, problem = read_sidecar_json(path, limit=MAX_SIDECAR_BYTES)
    if problem is not None:
        oversized = is_file(path) and path.stat().st_size > MAX_SIDECAR_BYTES
        tags.append(f"{'oversized' if oversized else 'bad'}-{what}-json")
        warnings.append(problem)
    return doc


def sidecars(path: Path) -> dict:
    """Annotations (JSON list of strings) and metadata (JSON object) beside the motion."""
    stem = _stem(path)
    tags: list[str] = []
    warnings: list[str] = []
    text: list[str] = []
    ann = _sidecar_json(path.with_name(f"{stem}_annotations.json"), tags, warnings, "annotations")
    if ann is not None:
        if isinstance(ann, list) and all(isinstance(a, str) for a in ann):
            text = [a.strip() for a in ann if a.strip()]
        else:
            tags.append("bad-annotations-json")
    meta = _sidecar_json(path.with_name(f"{stem}_meta.json"), tags, warnings, "meta")
    if meta is not None and not isinstance(meta, dict):
        tags.append("bad-meta-json")
        meta = None
    return {"text": text, "label": text[0] if text else None, "kit_meta": meta, "tags": tags, "warnings": warnings}


def sidecar_files(path: Path) -> list[Path]:
    """The annotations and metadata files `sidecars` reads, present or not."""
    stem = _stem(path)
    return [path.with_name(f"{stem}_annotations.json"), path.with_name(f"{stem}_meta.json")]
