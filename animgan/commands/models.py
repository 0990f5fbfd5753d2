"""`animgan models`: the pose-estimation models of the video adapter - fetch, convert, where, manual."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True)
    f = sub.add_parser("fetch", help="download the TFLite originals via pip/npm and convert them to ONNX")
    f.add_argument("--dest", type=Path, default=Path("~/.cache/animgan/models"))
    f.add_argument("--keep", action="store_true", help="keep the temporary folder")
    c = sub.add_parser("convert", help="convert extracted .tflite files (needs tf2onnx + tensorflow)")
    c.add_argument("--src", type=Path, required=True)
    c.add_argument("--dest", type=Path, required=True)
    sub.add_parser("where", help="show where the models are looked for and which are found")
    sub.add_parser("manual", help="print the manual steps")


def run(a: argparse.Namespace) -> int:
    from animgan.adapters import video_models as vm

    if a.action == "fetch":
        try:
            vm.fetch(a.dest, keep=a.keep)
        except (subprocess.CalledProcessError, RuntimeError, OSError, StopIteration) as e:
            print(f"fetch failed: {e}\n\n{vm.MANUAL_STEPS}", file=sys.stderr)
            return 1
    elif a.action == "convert":
        vm.convert_all(a.src, a.dest.expanduser())
    elif a.action == "where":
        for name in (vm.DETECTOR, *vm.LANDMARK.values()):
            found = vm.find_model(name)
            print(f"{name}: {found or 'missing'}")
        print("searched:", json.dumps([str(d) for d in vm.search_dirs()]))
    else:
        print(vm.MANUAL_STEPS)
    return 0
