"""One-line loading of a built data set, for researchers.

`load` gives the clips of a folder written by `animgan build` as one `pyarrow.Table`, read through
the manifests (every shard's SHA-256 and row count checked, a stage set made from other ingest
shards refused), filtered by split, kind and any provenance column.  `ClipDataset` serves the same
clips to PyTorch at their own lengths and `pad_collate` pads a batch to its longest clip with a
mask of the real frames.  `fps` and `skeleton` read the rate and the skeleton from the manifest.

    import animgan.data as ad
    clips = ad.load("OUT", split="train", where={"source": "bvh", "label": ["walk", "run"]})
    clips.to_pandas()                                   # provenance columns included

    from torch.utils.data import DataLoader
    ds = ad.ClipDataset(ad.snapshot("OUT"), split="train", kinds=("real", "augmented"))
    for batch in DataLoader(ds, batch_size=16, shuffle=True, collate_fn=ad.pad_collate):
        batch["rotations"]      # (B, T, 21, 4) float32, quaternions w, x, y, z; zeros past a clip's end
        batch["mask"]           # (B, T) bool, True on real frames; batch["lengths"] (B,)
        batch["label"]          # (B,) int64 into ds.vocab (sorted over all splits); -100 = no label

Only numpy, pyarrow and animgan's schemas and core are imported here: torch is imported when
`ClipDataset` is first used (it is a `torch.utils.data.Dataset`), so `load` works without torch.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from animgan.core import skeleton as sk
from animgan.schemas import manifest as mf
from animgan.schemas.shards import KINDS, SCHEMA, SPLITS

__all__ = ["load", "snapshot", "pad_collate", "fps", "skeleton", "NO_LABEL", "IGNORE_INDEX", "STAGE_DIRS", "FEATURES"]

NO_LABEL = "<none>"  # how a missing label is shown in counts (never a class: see IGNORE_INDEX)
# ClipDataset's label index for a clip without a label: torch's CrossEntropyLoss default
# ignore_index, so an unlabelled clip is left out of a classification loss instead of being a class
IGNORE_INDEX = -100
STAGE_DIRS = {"augmented": "augmented", "negative": "negatives"}  # kind -> OUT/<folder>/
FEATURES = {"rotations": (sk.N_JOINTS, 4), "root_position": (3,), "joint_positions": (sk.N_JOINTS, 3)}
FRAME_COLUMNS = tuple(FEATURES)
COLUMNS = tuple(SCHEMA.names)


def _names(value, valid: tuple[str, ...], what: str) -> list[str]:
    """`value` (one name or several) as a list, each checked against `valid`."""
    names = [value] if isinstance(value, str) else list(value)
    bad = [n for n in names if n not in valid]
    if bad or not all(isinstance(n, str) for n in names):
        raise ValueError(f"unknown {what} {', '.join(map(repr, bad or names))}; valid: {', '.join(valid)}")
    return names


def _column_mask(col: pa.ChunkedArray | pa.Array, name: str, values) -> pa.Array:
    """Rows whose `name` is one of `values` (a list column: any of its items is)."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    vals = list(values) if isinstance(values, (list, tuple, set, frozenset, np.ndarray)) else [values]
    is_list = pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type)
    item_type = arr.type.value_type if is_list else arr.type
    try:
        value_set = pa.array(vals, type=item_type)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as e:
        raise ValueError(f"where[{name!r}]: {vals!r} are not {item_type} values: {e}") from None
    if not is_list:
        return pc.is_in(arr, value_set=value_set)
    hit = pc.is_in(pc.list_flatten(arr), value_set=value_set)
    rows = pc.filter(pc.list_parent_indices(arr), hit).to_numpy(zero_copy_only=False)
    mask = np.zeros(len(arr), dtype=bool)
    mask[rows] = True
    return pa.array(mask)


def _check_where(where: Mapping[str, Any] | None) -> dict[str, Any]:
    if where is None:
        return {}
    if not isinstance(where, Mapping):
        raise ValueError(f"where must be a dict of column -> value or list of values, not {type(where).__name__}")
    _names(list(where), COLUMNS, "column")
    frames = [c for c in where if c in FRAME_COLUMNS]
    if frames:
        raise ValueError(
            f"where: frame column {frames[0]!r} cannot be filtered on; "
            f"valid: {', '.join(c for c in COLUMNS if c not in FRAME_COLUMNS)}"
        )
    return dict(where)


def _filter(table: pa.Table, splits: list[str] | None, kinds: list[str] | None, where: dict[str, Any]) -> pa.Table:
    """Rows of `table` in `splits` (None: all), of `kinds` (None: all) matching every `where`."""
    masks = []
    if splits is not None:
        masks.append(pc.is_in(table.column("split"), value_set=pa.array(splits, pa.string())))
    if kinds is not None:
        masks.append(pc.is_in(table.column("kind"), value_set=pa.array(kinds, pa.string())))
    masks += [_column_mask(table.column(c), c, v) for c, v in where.items()]
    if not masks:
        return table
    mask = masks[0]
    for m in masks[1:]:
        mask = pc.and_(mask, m)
    return table.filter(pc.fill_null(mask, False))


def _first_of_each(table: pa.Table) -> pa.Table:
    """Each seq_id once (its first row), in the table's order."""
    if table.num_rows == pc.count_distinct(table.column("seq_id")).as_py():
        return table
    idx = pa.table({"seq_id": table.column("seq_id"), "_row": pa.array(np.arange(table.num_rows))})
    first = idx.group_by("seq_id", use_threads=False).aggregate([("_row", "min")]).column("_row_min")
    return table.take(pa.array(np.sort(first.to_numpy())))


def load(
    out: str | Path,
    split: str | Iterable[str] | None = None,
    kinds: str | Iterable[str] | None = ("real",),
    where: Mapping[str, Any] | None = None,
    columns: Iterable[str] | None = None,
) -> pa.Table:
    """The clips of the built folder `out` as one Arrow table.

    Read through the manifests: every shard is checked against its SHA-256 and row count
    (`animgan.schemas.manifest.ManifestError` when one differs).  Kind "real" comes from the
    ingest set OUT/shards/, "augmented" from OUT/augmented/ and "negative" from OUT/negatives/
    (a stage set not made from the current ingest shards is refused with ManifestError; one
    that was not built raises ManifestError too).  `kinds=None`: every kind whose set is built.

    `split`: "train", "val", "test" or a list of them (None: all).  `where`: column -> value or
    list of values, e.g. {"source": "bvh", "label": ["walk", "run"]}; None matches a missing value,
    a list column (tags, text, derived_from) matches when any item does.  `columns`: the columns
    to return (None: all, provenance included).  Unknown names raise ValueError.
    """
    out = mf.snapshot(Path(out))  # one generation for every shard set read below
    splits = None if split is None else _names(split, SPLITS, "split")
    wanted = None if kinds is None else _names(kinds, KINDS, "kind")
    conds = _check_where(where)
    cols = None if columns is None else _names(columns, COLUMNS, "column")
    read = None if cols is None else [c for c in COLUMNS if c in {*cols, "seq_id", "split", "kind", *conds}]
    parts = [_filter(mf.read_table(out, columns=read), splits, wanted, conds)]
    for kind, sub in STAGE_DIRS.items():
        folder = out / sub
        if wanted is None and not (folder / mf.MANIFEST).is_file():
            continue
        if wanted is not None and kind not in wanted:
            continue
        if not (folder / mf.MANIFEST).is_file():
            raise mf.ManifestError(
                f"{folder}: no {kind} clips here (the stages did not run: `animgan build` "
                "without `--stages none` writes them)"
            )
        t = mf.read_stage_table(out, folder, columns=read)
        parts.append(_filter(t, splits, wanted, conds).cast(parts[0].schema))
    table = _first_of_each(pa.concat_tables(parts)) if len(parts) > 1 else parts[0]
    return table if cols is None else table.select(cols)


def snapshot(out: str | Path) -> Path:
    """The folder of the generation of `out` that is current at this instant
    (OUT/.generations/<id>/): read it, and every read sees that one whole generation, whatever a
    rebuild does meanwhile (it is kept on disk while readers may be on it; pipeline.outdir)."""
    return mf.snapshot(Path(out))


def fps(out: str | Path) -> float:
    """The data set's frame rate (the build's --fps) from its manifest."""
    return mf.rate(mf.load(Path(out)))[0]


def skeleton(out: str | Path) -> dict:
    """The skeleton the data set is expressed on (joints, parents, offsets_m, end_sites_m, axes,
    units, fps), as its manifest records it: all a reader needs for forward kinematics."""
    return mf.skeleton(mf.load(Path(out)))


def pad_collate(batch: list[dict]) -> dict:
    """A DataLoader `collate_fn` for `ClipDataset` items: each frame feature padded with zeros
    to the batch's longest clip, (B, T, ...) float32 tensors; "mask" (B, T) bool, True on a
    clip's real frames; "lengths" (B,) and "label" (B,) int64 tensors; "seq_id" a list."""
    import torch

    if not batch:
        raise ValueError("pad_collate: empty batch")
    lengths = np.array([int(item["length"]) for item in batch], dtype=np.int64)
    width = int(lengths.max())
    res: dict[str, Any] = {}
    for name in (f for f in FEATURES if f in batch[0]):
        frames = [np.asarray(item[name], dtype=np.float32) for item in batch]
        buf = np.zeros((len(batch), width, *frames[0].shape[1:]), dtype=np.float32)
        for b, x in enumerate(frames):  # over the batch, not the data set
            buf[b, : len(x)] = x
        res[name] = torch.from_numpy(buf)
    res["mask"] = torch.from_numpy(np.arange(width)[None, :] < lengths[:, None])
    res["lengths"] = torch.from_numpy(lengths)
    res["label"] = torch.as_tensor([int(item["label"]) for item in batch], dtype=torch.int64)
    res["seq_id"] = [item["seq_id"] for item in batch]
    return res


class _ClipData:
    """A map-style torch Dataset over variable-length clips (`torch.utils.data.Dataset`).

    `out_or_table`: a built folder (read with `load`: hashes checked, stale stage sets refused)
    or a table of shard rows.  `split`, `kinds`, `where`: as `load`.  `max_frames`: serve only
    a clip's first `max_frames` frames (None: whole clips).  `features`: the frame columns to
    serve, of "rotations" (T, 21, 4), "root_position" (T, 3), "joint_positions" (T, 21, 3).

    An item is a dict of float32 tensors (a copy), one per feature, plus "label" (an int64 tensor, index into `vocab`;
    IGNORE_INDEX, -100, for a clip without a label: never a class of its own),
    "seq_id" and "length" (frames served); batch items with `pad_collate` (also `.collate`).
    `vocab`: the sorted names of `label_field` ("label" or "style") over every split of the data
    set (the real clips and those of `kinds`; for a table, all of its rows), so train, val and
    test index alike; a missing label is in no vocabulary.  Pass `vocab=` to share another
    data set's vocabulary (a label it lacks raises ValueError).  `table` keeps each clip's
    provenance (every non-frame column), row i for item i; `lengths` its frames served.

    Frames live in one contiguous float32 buffer per feature (clip i is rows
    starts[i]:starts[i] + lengths[i]), not in per-clip Python objects.
    """

    collate = staticmethod(pad_collate)

    def __init__(
        self,
        out_or_table: str | Path | pa.Table,
        split: str | Iterable[str] | None = None,
        kinds: str | Iterable[str] | None = ("real",),
        where: Mapping[str, Any] | None = None,
        max_frames: int | None = None,
        features: Iterable[str] = ("rotations", "root_position"),
        vocab: list[str] | None = None,
        label_field: str = "label",
    ):
        from animgan.pipeline.rows import frames_flat

        self.features = tuple(_names(features, FRAME_COLUMNS, "feature"))
        if not self.features:
            raise ValueError(f"features: name at least one of {', '.join(FRAME_COLUMNS)}")
        if label_field not in ("label", "style"):
            raise ValueError(f"unknown label_field {label_field!r}; valid: label, style")
        if max_frames is not None and (
            not isinstance(max_frames, int) or isinstance(max_frames, bool) or max_frames < 1
        ):
            raise ValueError(f"max_frames must be a positive int or None, not {max_frames!r}")
        meta = [c for c in COLUMNS if c not in FRAME_COLUMNS]
        if isinstance(out_or_table, pa.Table):
            full = out_or_table
            need = {"seq_id", "split", "kind", label_field, *self.features}
            missing = sorted(need - set(full.column_names))
            if missing:
                raise ValueError(f"table lacks column(s) {', '.join(missing)}; valid tables have {', '.join(COLUMNS)}")
            splits = None if split is None else _names(split, SPLITS, "split")
            wanted = None if kinds is None else _names(kinds, KINDS, "kind")
            conds = _check_where(where)
            absent = [c for c in conds if c not in full.column_names]
            if absent:
                raise ValueError(f"unknown column {absent[0]!r}; valid: {', '.join(full.column_names)}")
            table = _filter(full, splits, wanted, conds)
            names = full.column(label_field)
            self.out, self.fps = None, None
        else:
            self.out = Path(out_or_table)
            table = load(self.out, split, kinds, where, columns=meta + list(self.features))
            vocab_kinds = None if kinds is None else sorted({"real", *_names(kinds, KINDS, "kind")})
            if (
                split is None
                and not where
                and (kinds is None or sorted(set(_names(kinds, KINDS, "kind"))) == vocab_kinds)
            ):
                names = table.column(label_field)  # already the whole data set
            else:
                names = load(self.out, None, vocab_kinds, columns=[label_field]).column(label_field)
            self.fps = fps(self.out)
        have = pc.unique(pc.drop_null(names)).to_pylist()
        self.vocab = sorted(have) if vocab is None else list(vocab)
        if NO_LABEL in self.vocab:
            raise ValueError(f"{NO_LABEL!r} is not a label: a clip without one gets index {IGNORE_INDEX}")
        self.label_field = label_field
        self.labels = self._index(table.column(label_field))
        self.seq_ids = table.column("seq_id").to_pylist()
        self._frames: dict[str, np.ndarray] = {}
        starts: np.ndarray | None = None
        for name in self.features:
            flat, st = frames_flat(table.column(name), int(np.prod(FEATURES[name])))
            if starts is not None and not np.array_equal(st, starts):
                raise ValueError(f"{name}: frame counts differ from {self.features[0]}'s")
            starts = st
            flat = flat.reshape(-1, *FEATURES[name])
            self._frames[name] = flat if flat.flags.writeable else flat.copy()
        if starts is None:  # never: self.features is not empty (checked above)
            raise ValueError(f"features: name at least one of {', '.join(FRAME_COLUMNS)}")
        self.starts = starts[:-1]
        lengths = np.diff(starts)
        if "n_frames" in table.column_names:
            n_frames = table.column("n_frames").to_numpy().astype(np.int64)
            if not np.array_equal(lengths, n_frames):
                raise ValueError("frame arrays do not hold n_frames frames (a malformed table)")
        self.lengths = lengths if max_frames is None else np.minimum(lengths, max_frames)
        self.max_frames = max_frames
        self.table = table.drop_columns([c for c in FRAME_COLUMNS if c in table.column_names])

    def _index(self, column) -> np.ndarray:
        """Each row's label as an index into the vocabulary; IGNORE_INDEX where it has none."""
        vocab = pa.array(self.vocab, pa.string())
        idx = pc.index_in(column, value_set=vocab)
        lost = pc.and_(pc.is_null(idx), pc.is_valid(column))
        if pc.any(lost).as_py():
            unknown = pc.unique(pc.filter(column, lost)).to_pylist()
            raise ValueError(
                f"label(s) {', '.join(map(repr, sorted(unknown)))} not in the vocabulary ({', '.join(self.vocab)})"
            )
        return pc.fill_null(idx, IGNORE_INDEX).to_numpy(zero_copy_only=False).astype(np.int64)

    def __len__(self) -> int:
        return len(self.seq_ids)

    def __getitem__(self, i) -> dict[str, Any]:
        n = len(self.seq_ids)
        i = int(i)
        if not -n <= i < n:
            raise IndexError(f"clip {i} out of range for {n} clips")
        i %= n
        import torch

        a, t = int(self.starts[i]), int(self.lengths[i])
        # tensors a model takes as they are; copies, so changing one never changes the data set
        item: dict[str, Any] = {name: torch.from_numpy(buf[a : a + t].copy()) for name, buf in self._frames.items()}
        item["label"] = torch.tensor(int(self.labels[i]), dtype=torch.int64)
        item["seq_id"] = self.seq_ids[i]
        item["length"] = t
        return item

    def __repr__(self) -> str:
        where = f" from {self.out}" if self.out is not None else ""
        return (
            f"ClipDataset({len(self)} clips{where}, {int(self.lengths.sum())} frames, "
            f"features={self.features}, {len(self.vocab)} {self.label_field} classes)"
        )


def __getattr__(name: str):
    # ClipDataset subclasses torch's Dataset, so it is made (and torch imported) on first use.
    if name == "ClipDataset":
        try:
            from torch.utils.data import Dataset
        except ImportError as e:
            raise ImportError(
                "animgan.data.ClipDataset needs torch (pip install 'animgan[train]'); animgan.data.load does not"
            ) from e
        cls = type(
            "ClipDataset",
            (_ClipData, Dataset),
            {"__module__": __name__, "__qualname__": "ClipDataset", "__doc__": _ClipData.__doc__},
        )
        globals()["ClipDataset"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), "ClipDataset"})
