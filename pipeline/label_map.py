"""`animgan build --label-map FILE`: one corpus's names for a label or a style (`normal`,
`childish`) replaced by another's (`neutral`, `childlike`) in every clip a build writes.  Applied
when the shards are assembled from the parts, not when inputs are read: the per-input parts stay
valid, and a changed map assembles new shards without reading any input again."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from animgan.adapters.base import printable

LABEL_MAP_FIELDS = ("label", "style")
LABEL_MAP_MAX_BYTES = 16 * 2**20


class LabelMapError(ValueError):
    """A label-map file that cannot be used as it is (the message says why, in one line)."""


@dataclass(frozen=True)
class LabelMap:
    """old name -> new name, per field (label, style).  Applied once: a new name is not looked
    up again, so {"a": "b", "b": "a"} swaps two names."""

    label: dict[str, str] = field(default_factory=dict)
    style: dict[str, str] = field(default_factory=dict)
    path: str | None = None  # the file it was read from (None: given in Python)
    sha256: str | None = None  # of that file's bytes, else of the mapping's canonical JSON

    def __bool__(self) -> bool:
        return bool(self.label or self.style)

    def mapping(self) -> dict[str, dict[str, str]]:
        """The renames, by field, keys sorted: what the shards depend on."""
        return {f: dict(sorted(getattr(self, f).items())) for f in LABEL_MAP_FIELDS if getattr(self, f)}

    def key(self) -> str:
        """The identity of the renames (not of the file's name or layout)."""
        return hashlib.sha256(json.dumps(self.mapping(), separators=(",", ":")).encode()).hexdigest()

    def counts(self, table: pa.Table) -> dict[str, Counter]:
        """Per field, how many rows of `table` (before apply) each old name renames."""
        out = {}
        for f, names in self.mapping().items():
            out[f] = Counter(v for v in table.column(f).to_pylist() if v in names)
        return out

    def apply(self, table: pa.Table) -> pa.Table:
        """`table` with its label and style columns renamed."""
        for f, names in self.mapping().items():
            at = table.schema.get_field_index(f)
            new = [names.get(v, v) if v is not None else None for v in table.column(f).to_pylist()]
            table = table.set_column(at, table.schema.field(at), pa.array(new, pa.string()))
        return table

    def record(self, renamed: Mapping[str, Mapping[str, int]]) -> dict:
        """What the manifest records: the file, its SHA-256, the renames and the rows each renamed
        (a name that renamed no row is listed with 0: a misspelt name shows)."""
        return {
            "path": self.path,
            "sha256": self.sha256,
            **self.mapping(),
            "renamed": {f: {old: int(renamed.get(f, {}).get(old, 0)) for old in m} for f, m in self.mapping().items()},
        }

    def unmatched(self, renamed: Mapping[str, Mapping[str, int]]) -> list[str]:
        """'field name' of each old name that renamed no clip."""
        return [f"{f} {old!r}" for f, m in self.mapping().items() for old in m if not renamed.get(f, {}).get(old)]


class _Object(dict):
    """A JSON object, with the names it gives more than once (json keeps the last silently)."""

    twice: list[tuple[str, object, object]]


def _object(pairs: list[tuple[str, object]]) -> _Object:
    out = _Object()
    out.twice = []
    for k, v in pairs:
        if k in out:
            out.twice.append((k, out[k], v))
        out[k] = v
    return out


def _given_once(obj: dict, what: str) -> None:
    for k, first, second in getattr(obj, "twice", []):
        if isinstance(first, str) and isinstance(second, str):
            raise LabelMapError(f"{what}{k!r} is mapped twice ({first!r} and {second!r}): a name has one new name")
        raise LabelMapError(f"{what}{k!r} is given twice")


def _valid_name(name: object, what: str) -> str:
    if not isinstance(name, str):
        raise LabelMapError(f"{what}: {json.dumps(name)[:40]} is not a string (names are strings)")
    if not name.strip() or printable(name) != name:
        raise LabelMapError(f"{what}: {name!r} is not a name (one line of text, not empty)")
    return name


def label_map_of(doc: object, path: str | None = None, sha256: str | None = None) -> LabelMap:
    """A LabelMap from its JSON form {"label": {old: new}, "style": {old: new}} (either key may be
    left out); LabelMapError says what is wrong with it."""
    if not isinstance(doc, dict):
        raise LabelMapError('give an object: {"label": {"old": "new"}, "style": {"old": "new"}}')
    _given_once(doc, "")
    unknown = sorted(set(doc) - set(LABEL_MAP_FIELDS))
    if unknown:
        raise LabelMapError(f"unknown key {unknown[0]!r} (the keys are label and style)")
    fields: dict[str, dict[str, str]] = {}
    for f in LABEL_MAP_FIELDS:
        names = doc.get(f, {})
        if not isinstance(names, dict):
            raise LabelMapError(f'{f}: give an object of old name -> new name ({{"old": "new"}})')
        _given_once(names, f"{f} ")
        fields[f] = {_valid_name(old, f): _valid_name(new, f"{f} {old!r}") for old, new in names.items()}
    if sha256 is None:
        sha256 = hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return LabelMap(fields["label"], fields["style"], path, sha256)


def read_label_map(path: str | Path) -> LabelMap:
    """The label map in the JSON file `path`; LabelMapError (its message names the file) when it
    cannot be read or is not a label map."""
    try:
        with open(path, "rb") as f:
            data = f.read(LABEL_MAP_MAX_BYTES + 1)
    except OSError as e:
        raise LabelMapError(f"{path}: {e.strerror or e}") from None
    if len(data) > LABEL_MAP_MAX_BYTES:
        raise LabelMapError(f"{path}: over {LABEL_MAP_MAX_BYTES // 2**20} MiB; not a label map")
    try:
        doc = json.loads(data.decode("utf-8"), object_pairs_hook=_object)
        return label_map_of(doc, str(path), hashlib.sha256(data).hexdigest())
    except UnicodeDecodeError:
        raise LabelMapError(f"{path}: not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise LabelMapError(f"{path}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except LabelMapError as e:
        raise LabelMapError(f"{path}: {e}") from None
