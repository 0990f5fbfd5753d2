"""The KIT-ML files beside an MMM motion: `<stem>_annotations.json` (texts) and `<stem>_meta.json`
(metadata), read leniently into labels and tags."""

from __future__ import annotations

import json
from pathlib import Path

from animgan.adapters.base import is_file

MAX_SIDECAR_BYTES = 4 * 1024**2


def _stem(path: Path) -> str:
    name = path.name
    return name[: -len("_mmm.xml")] if name.lower().endswith("_mmm.xml") else path.stem


def _sidecar_json(path: Path, tags: list[str], what: str):
    if not is_file(path):
        return None
    if path.stat().st_size > MAX_SIDECAR_BYTES:
        tags.append(f"oversized-{what}-json")
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        tags.append(f"bad-{what}-json")
        return None


def sidecars(path: Path) -> dict:
    """Annotations (JSON list of strings) and metadata (JSON object) beside the motion."""
    stem = _stem(path)
    tags: list[str] = []
    text: list[str] = []
    ann = _sidecar_json(path.with_name(f"{stem}_annotations.json"), tags, "annotations")
    if ann is not None:
        if isinstance(ann, list) and all(isinstance(a, str) for a in ann):
            text = [a.strip() for a in ann if a.strip()]
        else:
            tags.append("bad-annotations-json")
    meta = _sidecar_json(path.with_name(f"{stem}_meta.json"), tags, "meta")
    if meta is not None and not isinstance(meta, dict):
        tags.append("bad-meta-json")
        meta = None
    return {"text": text, "label": text[0] if text else None, "kit_meta": meta, "tags": tags}


def sidecar_files(path: Path) -> list[Path]:
    """The annotations and metadata files `sidecars` reads, present or not."""
    stem = _stem(path)
    return [path.with_name(f"{stem}_annotations.json"), path.with_name(f"{stem}_meta.json")]
