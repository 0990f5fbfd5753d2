"""`animgan build`: read motion files into validated Parquet shards, then run the stages."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from collections import Counter
from pathlib import Path

from animgan.commands import Interrupted, UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    from animgan.pipeline.splits import RULES as SPLIT_RULES

    p.add_argument("paths", nargs="+", help="files or folders (formats detected)")
    p.add_argument(
        "-o",
        "--out",
        required=True,
        help="output folder: new, empty, or one animgan built (never inside an input)",
    )
    p.add_argument(
        "--allow-nonempty-out",
        action="store_true",
        help="build into a folder that holds other files (they are never changed or deleted)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local worker processes (default: cores; 0: read in this process, for debugging)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="seconds an input may take before it is reported as hung (default: 10 min + 20 s per MB; 0: no limit)",
    )
    p.add_argument(
        "--executor",
        choices=["local", "ray"],
        default="local",
        help="local process pool (default) or Ray (pip install 'animgan[ray]')",
    )
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    p.add_argument(
        "--unit",
        choices=["m", "dm", "cm", "mm", "in", "ft", "cmu"],
        default=None,
        help="length unit of the sources (default: detected from leg length)",
    )
    p.add_argument("--up", choices=["y", "z"], default=None, help="up axis (default: detected)")
    p.add_argument("--joint-map", default=None, help="JSON: canonical body point -> rig joint name")
    p.add_argument(
        "--label-map",
        default=None,
        metavar="FILE",
        help='JSON {"label": {"old": "new"}, "style": {"old": "new"}}: names renamed in every clip, to reconcile '
        "corpora (normal/neutral); recorded in the manifest; give it on every build (a build without it keeps "
        "the sources' names)",
    )
    p.add_argument(
        "--fps",
        type=float,
        default=5.0,
        help="frame rate of the data set (default 5, the method's; the anti-alias cutoff is 0.4 x it)",
    )
    p.add_argument(
        "--max-frames",
        type=int,
        default=300,
        help="frames per clip at most (default 300; longer takes are cut into equal pieces)",
    )
    p.add_argument(
        "--lifter",
        default=None,
        help="2D -> 3D lifting model (ONNX) for OpenPose/Kinetics JSON "
        "(default: $ANIMGAN_LIFTER or ~/.cache/animgan/models/lifter.onnx)",
    )
    p.add_argument(
        "--body-model",
        default=None,
        metavar="NPZ",
        help="your SMPL / SMPL-H / SMPL-X model (.npz with v_template, shapedirs, J_regressor): SMPL "
        "parameters get each subject's own joints from its betas (default: a mean-shape template)",
    )
    p.add_argument("--shard-rows", type=int, default=256, help="clips per shard")
    p.add_argument(
        "--max-memory",
        type=float,
        default=None,
        metavar="MB",
        help="memory one input may take (default: 512 MB + 16 x its size; 0: no limit)",
    )
    p.add_argument(
        "--wait", action="store_true", help="if another build holds OUT, wait for it instead of exiting (code 75)"
    )
    p.add_argument(
        "--split-by",
        choices=list(SPLIT_RULES),
        default=SPLIT_RULES[0],
        help="what a split is assigned to: official (the source's benchmark split, else subject, "
        "else take; default), subject (else take), take",
    )
    p.add_argument(
        "--keep-duplicates",
        action="store_true",
        help="keep near-identical clips of different inputs (linked by group_id; default: the first)",
    )
    p.add_argument("--strict", action="store_true", help="exit 1 if any input was refused")
    p.add_argument(
        "--follow-links",
        action="store_true",
        help="read links in the input folders that point outside them (default: reported, not read; "
        "a link into OUT is never read)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "--stages",
        default="all",
        help="stages after ingest: all, none, or a comma list (embedding,augment,negatives,main_joints)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every stage (deterministic)")
    p.add_argument("--embedding", default=None, help="use this pose-embedding ONNX instead of training one")
    p.add_argument("--embedding-poses", type=int, default=1_000_000, help="poses sampled to train the embedding")
    p.add_argument(
        "--embedding-epochs",
        type=int,
        default=None,
        help="epochs of the pose embedding (default 30)",
    )


def run(a) -> int:
    started = time.time()
    if isinstance(sys.stdout, io.TextIOWrapper):  # a log of 2>&1: the lines in the order they were said
        with contextlib.suppress(ValueError):
            sys.stdout.reconfigure(line_buffering=True)
    # on a terminal, a line before the second of imports; not in logs, where a usage error stays one line
    if sys.stderr.isatty():
        _progress(a, f"animgan build: looking for inputs in {_named(a.paths)}")
    if a.executor == "local" and a.workers != 0:
        from animgan.pipeline import fork_server

        fork_server.start()  # the workers' imports, on the other core while this process imports
    from animgan.pipeline import outlock
    from animgan.pipeline.ingest import Settings

    if not a.fps > 0 or a.fps > 240:
        raise UsageError(f"--fps {a.fps:g}: give a rate above 0 and at most 240")
    if a.max_frames < 2:
        raise UsageError(f"--max-frames {a.max_frames}: a clip needs at least 2 frames")
    settings = Settings(
        unit=a.unit,
        up=a.up,
        joint_map=a.joint_map,
        max_frames=a.max_frames,
        fps=a.fps,
        lifter=a.lifter,
        body_model=a.body_model,
    )
    for opt, f in (("--joint-map", a.joint_map), ("--lifter", a.lifter), ("--body-model", a.body_model)):
        if f and not Path(f).is_file():
            raise UsageError(f"{opt} {f}: no such file")
    label_map = check_option_files(a)
    if nothing_to_build(a):
        return 1
    from animgan.pipeline import outdir
    from animgan.schemas import manifest as mf

    root = Path(a.out)
    outdir.claim(root, a.paths, a.allow_nonempty_out)
    # one lock across ingest and stages, and one generation: readers get both or neither
    with outlock.hold(root, wait=a.wait):
        before = _published_label_map(root)
        stage = outdir.begin(root)
        code = build_and_stages(a, root, stage, settings, label_map)
        gid = outdir.publish(root, stage)
    if before and not label_map:
        print(
            f"note: the previous generation renamed labels with {before.get('path') or 'a label map'}; this one has "
            "the sources' own names (give --label-map on every build to keep them renamed)"
        )
    print(f"published {root / mf.GENERATIONS / gid} ({root / mf.CURRENT} names it; readers of older ones keep theirs)")
    if not a.quiet:
        print(f"build took {time.time() - started:.1f} s")
    return code


def _progress(a, line: str) -> None:
    """A progress line (stderr, with the bars; none with -q)."""
    if not a.quiet:
        print(line, file=sys.stderr, flush=True)


def _named(paths: list[str], show: int = 3) -> str:
    return ", ".join(paths[:show]) + (f" and {len(paths) - show} more" if len(paths) > show else "")


def _published_label_map(root: Path) -> dict | None:
    """The label map of the generation `root` serves now (None: none, or nothing built yet)."""
    from animgan.schemas import manifest as mf

    try:
        return mf.label_map(mf.load(root))
    except (mf.ManifestError, OSError):
        return None


def build_and_stages(a, root: Path, out: Path, settings, label_map=None) -> int:
    """Ingest and stages into `out`, the staging generation of `root` (published by the caller)."""
    from animgan.pipeline.build import build
    from animgan.pipeline.local_pool import BuildInterrupted
    from animgan.schemas import manifest as mf

    try:
        m = build(
            a.paths,
            root,
            settings=settings,
            workers=a.workers,
            shard_rows=a.shard_rows,
            progress=not a.quiet,
            executor=a.executor,
            address=a.address,
            timeout_s=a.timeout,
            max_memory_mb=a.max_memory,
            lock=False,
            split_by=a.split_by,
            keep_duplicates=a.keep_duplicates,
            into=out,
            follow_links=a.follow_links,  # a link into OUT is never read
            label_map=label_map,
        )
    except KeyboardInterrupt as e:
        done = f"{e.done} of {e.total} inputs read and kept; " if isinstance(e, BuildInterrupted) else ""
        raise Interrupted(f"build of {root} interrupted: {done}rerun the same command to resume") from None
    t = m["totals"]
    print(
        f"built {a.out}: {t['clips']} clips, {t['frames']} frames from {t['ok']}/{t['inputs']} "
        f"inputs in {len(m['shards'])} shard(s)"
    )
    failed = [i for i in m["inputs"] if i["status"] == "failed"]
    dups = [i for i in m["inputs"] if i["status"] == "duplicate"]
    for i in dups:
        print(f"  duplicate: {i['error']}")
    near, left_out = t.get("near_duplicates", 0), t.get("near_duplicates_dropped", 0)
    if near:
        how = (
            f"{left_out} left out as copies from another collection, {near - left_out} kept" if left_out else "all kept"
        )
        print(
            f"  {near} clip(s) repeat a clip of another input ({how}; each set in one split; listed in "
            f"the new generation's {mf.REPORT})"
        )
    sp = m.get("split", {})
    print(f"  splits by {sp.get('rule')}: {sp.get('groups')} group(s) of takes, clips {sp.get('clips')}")
    if failed:
        print(f"{len(failed)} input(s) refused (also in the new generation's {mf.REPORT}):")
        for i in failed:
            print(f"  {i['error']}")
    report = json.loads((out / mf.REPORT).read_text())
    print_label_map(mf.label_map(m), report.get("label_map_unmatched") or [])
    if not a.quiet:
        print_reused(report.get("reused") or {})
    print_ignored(report.get("ignored", []), [i["path"] for i in m["inputs"]])
    for opt, names in (report.get("options_not_used") or {}).items():
        print(
            f"note: --{opt.replace('_', '-')} does not apply to the {', '.join(names)} input(s): "
            "those formats carry that themselves"
        )
    if a.stages != "none":
        from animgan.pipeline.card import write_card
        from animgan.pipeline.stages import StageSettings, run_stages

        st = StageSettings(
            seed=a.seed,
            embedding_poses=a.embedding_poses,
            embedding_epochs=a.embedding_epochs,
            embedding_model=a.embedding,
        )
        only = None if a.stages == "all" else a.stages.split(",")
        try:
            run_stages(out, st, progress=not a.quiet, only=only, on_stage=print_stage)
            print(f"card: {mf.GENERATIONS}/<new>/{write_card(out).relative_to(out)}")
        except KeyboardInterrupt:
            raise Interrupted(
                f"stages of {a.out} interrupted: the ingest shards are complete; rerun the same "
                "command to finish the stages"
            ) from None
    if a.strict and failed:
        return 1
    return 0


def print_stage(name: str, r: dict) -> None:
    """A stage's line, as it ends."""
    if r.get("reason"):
        print(f"stage {name}: {r['status']} ({r['reason']})", flush=True)
    elif r.get("reused"):
        print(f"stage {name}: {r['status']}, reused (same shards and settings as before)", flush=True)
    else:
        print(f"stage {name}: {r['status']} in {r['seconds']} s", flush=True)


def print_reused(reused: dict) -> None:
    """What a rebuild took from the previous build (nothing is said on a first build)."""
    kept = reused.get("inputs_unchanged", 0)
    if not kept:
        return
    total = kept + reused.get("inputs_read", 0)
    shards = "the shards too (same rows)" if reused.get("shards") else "shards written again"
    print(f"  reused: {kept} of {total} input(s) unchanged (their parts; {total - kept} read again), {shards}")


def print_label_map(rec: dict | None, unmatched: list[str], show: int = 8) -> None:
    """The renames the shards went through, and any name of the map that renamed no clip (a
    misspelt name would otherwise go unnoticed)."""
    if not rec:
        return
    renamed = rec.get("renamed") or {}
    pairs = [
        f"{f} {old} -> {new} ({renamed.get(f, {}).get(old, 0)} clips)"
        for f in ("label", "style")
        for old, new in (rec.get(f) or {}).items()
    ]
    more = f"; ... and {len(pairs) - show} more (the manifest lists them)" if len(pairs) > show else ""
    print(f"  renamed by {rec.get('path') or 'the label map'}: " + "; ".join(pairs[:show]) + more)
    if unmatched:
        print(f"note: --label-map {rec.get('path')}: {', '.join(unmatched)} matched no clip (nothing renamed)")


def check_option_files(a):
    """Option files read by every input's adapter, checked once before anything is built: a bad
    one is one usage error naming it, not every input refused for the same reason.  Returns the
    label map (label_map.LabelMap; None without --label-map)."""
    from animgan.adapters.base import load_joint_map
    from animgan.pipeline.label_map import LabelMapError, read_label_map

    if a.joint_map:
        try:
            load_joint_map(a.joint_map)
        except (OSError, ValueError) as e:
            raise UsageError(f"--joint-map {a.joint_map}: {getattr(e, 'strerror', None) or e}") from None
    if a.label_map is None:
        return None
    try:
        return read_label_map(a.label_map)  # its message names the file
    except LabelMapError as e:
        raise UsageError(f"--label-map {e}") from None


def nothing_to_build(a) -> bool:
    """Whether no path named can be an input (all missing, special files...): said in one line
    (exit 1, as a refused input), before OUT is touched; an empty data set would replace OUT's."""
    import sys

    from animgan.pipeline.inputs import nothing_to_read

    line = nothing_to_read(a.paths)  # an input inside OUT: outdir.claim's usage error says it
    if line:
        print(f"animgan: {line}", file=sys.stderr)
    return line is not None


def print_ignored(ignored: list[str], inputs: list[str], show: int = 20) -> None:
    """Files the folder walk passed over: a count by extension, and by name those with an extension
    some adapter reads (a damaged export looks like that, and would otherwise go unnoticed), except
    an input's sidecars (`take.json`, `take.labels.json` beside `take.bvh`)."""
    if not ignored:
        return
    from animgan.adapters.base import claimants, why_unread

    exts = Counter(Path(p).suffix.lower() or "(none)" for p in ignored)
    print(
        f"{len(ignored)} file(s) in the folders no adapter reads, left out: "
        + ", ".join(f"{n} {e}" for e, n in exts.most_common())
    )
    stems = {(Path(p).parent, Path(p).name.split(".")[0]) for p in inputs}
    suspect = [p for p in ignored if claimants(Path(p)) and (Path(p).parent, Path(p).name.split(".")[0]) not in stems]
    for p in suspect[:show]:
        print(f"  {p}: {why_unread(Path(p))}")
    if len(suspect) > show:
        print(f"  ... and {len(suspect) - show} more (report.json lists them all)")
