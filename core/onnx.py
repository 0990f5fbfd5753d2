"""The project's own ONNX models (pose embedding, lifter) under onnxruntime: one cached session
per process, model file and thread count.  Here, in core, because readers (the lifter) and stages
(the pose embedding) both run them."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from animgan.core.files import file_version


@lru_cache(maxsize=16)
def _session(path: str, threads: int, stamp: tuple[int, ...]):
    """Cached per (path, threads, file identity): a retrained model at the same path reloads."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    return ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])


def session(path: str | Path, threads: int = 1, what: str = "ONNX"):
    """The cached onnxruntime session of `path`; a file that is not a model raises ValueError
    naming the file and `what` model it was meant to be."""
    p = str(Path(path).resolve())
    st = Path(p).stat()
    try:
        return _session(p, threads, file_version(st))
    except Exception as e:  # onnxruntime raises its own types for a file that is not a model
        raise ValueError(f"{path}: not a usable {what} model: {type(e).__name__}: {str(e)[:200]}") from None
