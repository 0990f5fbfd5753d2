"""`animgan preview`: draw the detected keypoints and the retargeted skeleton of a video (PNG)."""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video")
    p.add_argument("-o", "--output", required=True, help="PNG to write")
    p.add_argument("--frames", type=int, default=4)


def run(a: argparse.Namespace) -> int:
    from animgan.adapters.base import AdapterError
    from animgan.adapters.video_preview import preview

    try:
        print(preview(a.video, a.output, frames=a.frames))
    except AdapterError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0
