"""Resampling by time to the data set's rate (5 fps by default), with an anti-alias low-pass
before decimation whose cutoff follows that rate."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.interpolate import interp1d

TARGET_FPS = 5.0
# Zero-phase Butterworth, order 4 run forwards and backwards (effective order 8), cut off at 0.4x
# the output rate: 2.0 Hz at 5 fps sits below its 2.5 Hz Nyquist frequency, and content that
# would alias is down > 40 dB at 5 Hz (8 Hz at 20 fps, and so on).
CUTOFF_FRACTION = 0.4
CUTOFF_HZ = CUTOFF_FRACTION * TARGET_FPS
ORDER = 4


def lowpass(data: np.ndarray, fps: float, cutoff_hz: float = CUTOFF_HZ) -> np.ndarray:
    """Zero-phase low-pass along axis 0.  NaNs are bridged for filtering and put back."""
    if fps <= 2.2 * cutoff_hz or len(data) < 4:
        return np.array(data, dtype=np.float64, copy=True)
    x = np.asarray(data, dtype=np.float64)
    flat = x.reshape(len(x), -1)
    mask = np.isnan(flat)
    if mask.any():
        flat = _bridge_nans(flat)
    sos, zi = _butter(ORDER, float(cutoff_hz), float(fps))
    padlen = min(len(flat) - 1, 3 * int(np.ceil(fps / cutoff_hz)))
    out = sosfiltfilt(sos, zi, flat, padlen)
    out[mask] = np.nan
    return out.reshape(x.shape)


@lru_cache(maxsize=64)
def _butter(order: int, cutoff_hz: float, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """The filter's second-order sections and their steady state (signal.sosfilt_zi), once per
    filter (read-only: cached)."""
    from scipy import signal  # here: scipy.signal costs 0.6 s to import, and a build's parent never filters

    sos = signal.butter(order, cutoff_hz, btype="low", fs=fps, output="sos")
    zi = signal.sosfilt_zi(sos)
    sos.flags.writeable = zi.flags.writeable = False
    return sos, zi


def sosfiltfilt(sos: np.ndarray, zi: np.ndarray, x: np.ndarray, padlen: int) -> np.ndarray:
    """signal.sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=padlen) for x (T, D) and
    0 < padlen < T, given zi = signal.sosfilt_zi(sos), which that call works out anew each time
    (0.18 ms: a call on a 200-frame take's 75 columns took 0.80 ms, this one 0.57, timed in one
    process).  The same steps on the same values (an odd extension, then forwards and backwards
    from the steady state), so the same result to the bit (tests/test_resample.py)."""
    from scipy import signal

    sos = np.array(sos)  # sosfilt takes a writable copy (the cached one is read-only)
    ext = np.concatenate((2 * x[:1] - x[padlen:0:-1], x, 2 * x[-1:] - x[-2 : -(padlen + 2) : -1]))
    z = zi[:, :, None]  # (sections, 2, 1): broadcast over the columns
    y, _ = signal.sosfilt(sos, ext, axis=0, zi=z * ext[:1])
    y, _ = signal.sosfilt(sos, y[::-1], axis=0, zi=z * y[-1:])
    return y[::-1][padlen:-padlen]


def _bridge_nans(flat: np.ndarray) -> np.ndarray:
    out = flat.copy()
    idx = np.arange(len(out))
    for c in range(out.shape[1]):  # per column, not per frame
        bad = np.isnan(out[:, c])
        if bad.all():
            out[:, c] = 0.0
        elif bad.any():
            out[bad, c] = np.interp(idx[bad], idx[~bad], out[~bad, c])
    return out


def target_times(times: np.ndarray, fps: float = TARGET_FPS) -> np.ndarray:
    """Output frame times: every 1/fps seconds from the first source frame to the last."""
    t0, t1 = float(times[0]), float(times[-1])
    n = int(np.floor((t1 - t0) * fps + 1e-6)) + 1
    return t0 + np.arange(n) / fps


def resample(
    data: np.ndarray, times: np.ndarray, source_fps: float, fps: float = TARGET_FPS
) -> tuple[np.ndarray, np.ndarray]:
    """Low-pass `data` (T, ...) sampled at `times` and interpolate it at `fps`.

    Returns (new_times, new_data).  Correct for any source rate (24, 29.97, 30, 59.94, 60, 100,
    120, 250 Hz, ...) and for non-uniform time stamps, since it interpolates by time."""
    times = np.asarray(times, dtype=np.float64)
    new_t = target_times(times, fps)
    if len(times) == 1:
        return new_t, np.asarray(data, dtype=np.float64)[:1].copy()
    filtered = lowpass(data, source_fps, cutoff_hz=CUTOFF_FRACTION * fps)
    f = interp1d(
        times,
        filtered,
        axis=0,
        kind="linear",
        assume_sorted=True,
        bounds_error=False,
        fill_value=(filtered[0], filtered[-1]),
    )
    return new_t, f(new_t)
