"""The training runs shown beside the build (`animgan view OUT --run RUN ...`): what each run folder
holds (model, rate, loss curves, evaluation figures), its curves as data for the page, and clips
generated on demand from its checkpoint with generation's own functions (model.generate), kept
in memory.  torch is imported only when a clip is first generated."""

from __future__ import annotations

import csv
import json
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from animgan.core.motion import Clip

if TYPE_CHECKING:
    from animgan.model.sampler import Sampler

# model.checkpoint's file names (importing it imports torch: the page lists runs without it)
LAST, METRICS, VAL_METRICS, CURVES = "last.pt", "metrics.csv", "val.csv", "loss_curves.png"
SUMMARY = "summary.json"
EVALUATION = "results.json"  # an evaluation report folder (model.evaluate) holds it
EVALUATION_FIGURES = (("metrics.png", "evaluation: metrics"), ("clips.png", "evaluation: clips side by side"))
CURVE_GROUPS = {
    "generator": ("loss_g_adv", "loss_st", "loss_g_ms", "loss_g"),
    "discriminator": ("loss_d", "d_real", "d_fake", "d_neg"),
}
MAX_POINTS = 400
MAX_SAMPLES = 6
MODEL_NAMES = {"stc": "STC-GAN", "cgan": "C-GAN"}


class NotARun(ValueError):
    """A --run folder without a checkpoint."""


class GenerationRefused(ValueError):
    """This run cannot generate from this reference (another rate, an unknown label)."""


@dataclass(frozen=True)
class Figure:
    title: str
    path: Path  # found when the viewer started; only these files are served


@dataclass(frozen=True)
class Run:
    path: Path
    name: str
    model: str  # "stc", "cgan" (from summary.json; "" when the run has none yet)
    fps: float | None
    summary: dict = field(default_factory=dict)
    figures: tuple[Figure, ...] = ()
    verdicts: tuple[str, ...] = ()  # the evaluation reports' verdict lines

    @property
    def title(self) -> str:
        return f"{MODEL_NAMES.get(self.model, self.model or 'run')} · {self.name}"


def _json(path: Path) -> dict:
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


def open_run(path: str | Path) -> Run:
    """A run folder: its checkpoint must be there; its figures are what it has of CURVES and of
    evaluation reports in it (the folder itself or a folder inside it holding results.json)."""
    path = Path(path)
    if not (path / LAST).is_file():
        raise NotARun(f"{path}: no {LAST} (not a training run, or not trained yet)")
    summary = _json(path / SUMMARY)
    figures = [Figure("loss curves", path / CURVES)] if (path / CURVES).is_file() else []
    verdicts = []
    reports = [path] + sorted(p for p in path.iterdir() if p.is_dir() and not p.is_symlink())
    for folder in reports:
        if not (folder / EVALUATION).is_file():
            continue
        where = "" if folder == path else f" ({folder.name})"
        figures += [Figure(t + where, folder / n) for n, t in EVALUATION_FIGURES if (folder / n).is_file()]
        text = (_json(folder / EVALUATION).get("verdict") or {}).get("text")
        if isinstance(text, str):
            verdicts.append(text)
    fps = summary.get("fps")
    home = path.resolve()  # a figure that is a link out of the run folder is not served
    figures = [f for f in figures if f.path.resolve().is_relative_to(home)]
    return Run(
        path,
        home.name,
        str(summary.get("model") or ""),
        float(fps) if isinstance(fps, (int, float)) else None,
        summary,
        tuple(figures),
        tuple(verdicts),
    )


def _binned(x: np.ndarray, n: int) -> np.ndarray:
    """Means over n equal bins (the page draws a few hundred points of a long run)."""
    if len(x) <= n:
        return x
    edges = np.linspace(0, len(x), n + 1).astype(int)
    sums = np.add.reduceat(np.nan_to_num(x), edges[:-1])
    return sums / np.diff(edges)


def _table(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = {}
    for k in rows[0].keys() if rows else ():
        try:
            out[k] = np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
        except ValueError:
            continue
    return out


def _finite(x: np.ndarray) -> list:
    return [round(float(v), 5) if np.isfinite(v) else None for v in x]


def curves(run: Run, max_points: int = MAX_POINTS) -> dict:
    """The run's curves per group, binned to at most `max_points` steps; val per epoch."""
    steps = _table(run.path / METRICS)
    out: dict = {"groups": {}, "val": {}}
    if "step" in steps:
        out["step"] = _finite(_binned(steps["step"], max_points))
        for group, names in CURVE_GROUPS.items():
            have = {n: _finite(_binned(steps[n], max_points)) for n in names if n in steps and np.any(steps[n] != 0)}
            if have:
                out["groups"][group] = have
    val = _table(run.path / VAL_METRICS)
    if "epoch" in val:
        out["val"] = {k: _finite(v) for k, v in val.items() if k != "step"}
    return out


class Generations:
    """Clips generated from a run for a reference, by (run, reference, n, seed), the last few kept."""

    def __init__(self, size: int = 32):
        self.size = size
        self.cache: OrderedDict[tuple, list[tuple[np.ndarray, np.ndarray]]] = OrderedDict()
        self.samplers: dict[Path, Sampler] = {}
        self.lock = threading.Lock()  # one generation at a time: torch on a small CPU

    def generate(self, run: Run, ref: Clip, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """n clips (rotations (T, 21, 4), root (T, 3)) for `ref`, as `animgan generate` makes them
        (normalised, feet planted; the evaluation's sampler), without writing files."""
        key = (run.path, ref.seq_id, int(n), int(seed))
        with self.lock:
            if key in self.cache:
                self.cache.move_to_end(key)
                return self.cache[key]
            from animgan.model import generate as gen
            from animgan.model.sampler import Sampler

            try:
                if run.path not in self.samplers:
                    self.samplers[run.path] = Sampler(run.path)
                sampler = self.samplers[run.path]
            except (gen.GenerationError, FileNotFoundError) as e:  # a damaged checkpoint, no embedding
                raise GenerationRefused(str(e)) from None
            if abs(sampler.fps - float(ref.fps)) > 1e-9:
                raise GenerationRefused(f"{run.name} was trained at {sampler.fps:g} fps; this clip is {ref.fps:g} fps")
            try:
                out = sampler.sample(ref, n, seed)
            except ValueError as e:  # a label the run was not trained on
                raise GenerationRefused(str(e)) from None
            self.cache[key] = out
            while len(self.cache) > self.size:
                self.cache.popitem(last=False)
            return out
