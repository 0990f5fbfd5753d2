"""SMPL parameter files loaded safely: `.npz` without pickle, its sizes bounded first; torch files weights_only.

An `.npz` is refused before anything is decompressed when its arrays unpack to over `UNPACK_RATIO`
times its size or declare over `MAX_FRAMES` frames; it is loaded with `allow_pickle=False`.  A torch
file is loaded with `torch.load(weights_only=True)` only: tensors and plain containers.  Read by
`animgan.adapters.smpl`.
"""

from __future__ import annotations

import pickle
import re
import warnings
import zipfile
from pathlib import Path
from tokenize import TokenError

import numpy as np

from animgan.adapters.base import AdapterError, npy_header

MAX_FRAMES = 10_000_000
# np.savez stores arrays as they are and savez_compressed packs motion ~2-4x: a file that unpacks
# to over 100x its size (and 64 MB) is refused before anything is decompressed
UNPACK_RATIO = 100
MAX_UNPACKED_FLOOR = 64 << 20


def npz_members(path: Path) -> set[str]:
    try:
        with zipfile.ZipFile(path) as z:
            return {n[:-4] for n in z.namelist() if n.endswith(".npy")}
    except (OSError, zipfile.BadZipFile):
        return set()


TORCH_SUFFIXES = (".pt", ".pth")


def torch_pickle(path: Path) -> bytes | None:
    """The raw pickle stream of a torch.save zip (`<name>/data.pkl`), read as bytes, never run."""
    try:
        with zipfile.ZipFile(path) as z:
            name = next((n for n in z.namelist() if n.endswith("/data.pkl") or n == "data.pkl"), None)
            if name is None or z.getinfo(name).file_size > 1 << 20:
                return None
            return z.read(name)
    except (OSError, zipfile.BadZipFile, KeyError):
        return None


def _frames_in(z: zipfile.ZipFile, member: str) -> int:
    """The first dimension an .npz member's header declares, without reading its data."""
    with z.open(member + ".npy") as f:
        header = npy_header(f)
    if header is None:
        raise ValueError(f"{member} has no readable array header")
    dtype, shape = header
    if dtype.hasobject:
        raise ValueError(f"{member} holds Python objects")
    return shape[0] if shape else 1


def _load_torch(path: Path) -> dict[str, np.ndarray]:
    """A torch file of SMPL parameters, with `torch.load(weights_only=True)` (tensors and plain
    containers only: anything else in it is refused, never built).  GVHMR's layout nests them:
    `smpl_params_global` (world, Y up) is used, else `smpl_params_incam` (the camera's frame)."""
    try:
        import torch
    except ImportError:
        raise AdapterError(path, "reading a torch file needs torch (pip install 'animgan[train]')") from None
    try:
        with warnings.catch_warnings():
            # torch's note on an uncommon pickle protocol asks to file an issue with torch; what
            # the user needs is the outcome (read, or refused below), not that note on the console
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise AdapterError(path, _pickled_objects(e)) from None
    except Exception as e:  # torch raises RuntimeError, EOFError, zip errors, ...
        first = (str(e).splitlines() or [""])[0].split(". ")[0]  # torch's first sentence says what failed
        raise AdapterError(path, f"not a readable torch file: {first[:160]}") from None
    if not isinstance(obj, dict):
        raise AdapterError(path, f"holds a {type(obj).__name__}, not a dict of SMPL parameters")
    params, frame = obj, None
    for key, where in (("smpl_params_global", "world"), ("smpl_params_incam", "camera")):
        if isinstance(obj.get(key), dict):
            params, frame = obj[key], where
            break
    out = {
        k: (v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v))
        for k, v in params.items()
        if isinstance(v, (torch.Tensor, int, float, str))
    }
    for k in ("fps", "frame", "up"):
        if k in obj and k not in out and isinstance(obj[k], (int, float, str)):
            out[k] = np.asarray(obj[k])
    if frame is not None:
        out["frame"] = np.asarray(frame)
    return out


_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")  # the class or function a refused pickle names
_REFUSED = re.compile(r"WeightsUnpickler error:\s*([^\n]+)")


def _pickled_objects(e: Exception) -> str:
    """The refusal of a torch file holding more than tensors and plain containers, in our words:
    torch's own message goes on to say how to load the file anyway (unpickling it, which can run
    whatever it names), and a refusal must not read as that advice."""
    named = _GLOBAL.search(str(e))
    if named:
        return (
            f"holds pickled Python objects (it names {named.group(1)}), which animgan will not unpickle: "
            "only tensors and plain containers are read from a torch file"
        )
    detail = _REFUSED.search(str(e))
    what = f" ({detail.group(1).strip().split('. ')[0][:80]})" if detail else ""
    return (
        f"holds a pickle stream that is not plain tensors{what}, which animgan will not unpickle: "
        "only tensors and plain containers are read from a torch file"
    )


def load_arrays(path: Path) -> dict[str, np.ndarray]:
    if path.suffix.lower() in TORCH_SUFFIXES:
        return _load_torch(path)
    try:
        with zipfile.ZipFile(path) as z:
            unpacked = sum(i.file_size for i in z.infolist())
            if unpacked > max(MAX_UNPACKED_FLOOR, UNPACK_RATIO * path.stat().st_size):
                raise AdapterError(
                    path,
                    f"its arrays unpack to {unpacked} bytes from {path.stat().st_size} "
                    f"(over {UNPACK_RATIO}x: a zip bomb, or not a motion file)",
                )
            for m in ("poses", "trans", "global_orient", "body_pose", "transl"):
                if m + ".npy" in z.namelist() and _frames_in(z, m) > MAX_FRAMES:
                    raise AdapterError(path, f"{m} declares over {MAX_FRAMES} frames")
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (SyntaxError, TypeError, TokenError) as e:  # a header numpy cannot parse
        raise AdapterError(path, f"unreadable .npz: an array header is malformed ({e})") from None
    except ValueError as e:
        if "allow_pickle" in str(e) or "Object arrays" in str(e) or "Python objects" in str(e):
            raise AdapterError(
                path, "an array holds Python objects (needs pickle, which animgan never loads)"
            ) from None
        raise AdapterError(path, f"unreadable .npz: {e}") from None
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise AdapterError(path, f"unreadable .npz: {e}") from None
