import numpy as np
import pytest

from animgan.ops import resample

RATES = [24.0, 29.97, 30.0, 59.94, 60.0, 100.0, 120.0, 250.0]


@pytest.mark.parametrize("fps", RATES)
def test_slow_motion_passes_and_times_are_exact(fps):
    t = np.arange(int(20 * fps)) / fps
    slow = np.sin(2 * np.pi * 0.4 * t)[:, None]
    new_t, out = resample.resample(slow, t, fps)
    np.testing.assert_allclose(np.diff(new_t), 0.2, atol=1e-9)
    assert new_t[0] == 0.0 and new_t[-1] <= t[-1] + 1e-9 and t[-1] - new_t[-1] < 0.2
    want = np.sin(2 * np.pi * 0.4 * new_t)
    inner = slice(5, -5)  # away from the edges
    assert np.abs(out[inner, 0] - want[inner]).max() < 0.03


@pytest.mark.parametrize("fps", RATES)
def test_content_above_nyquist_does_not_alias(fps):
    t = np.arange(int(20 * fps)) / fps
    # 4.9 Hz would alias to 0.1 Hz at 5 fps without the low-pass
    fast = np.sin(2 * np.pi * 4.9 * t)[:, None]
    _, out = resample.resample(fast, t, fps)
    assert np.abs(out[5:-5, 0]).max() < 0.05


def test_naive_decimation_would_alias():
    """The check above can fail: plain sampling of the same signal aliases strongly."""
    fps = 30.0
    t = np.arange(600) / fps
    new_t = resample.target_times(t)
    naive = np.sin(2 * np.pi * 4.9 * new_t)
    assert np.abs(naive).max() > 0.5


def test_non_uniform_times_and_nan_bridging():
    t = np.cumsum(np.random.default_rng(0).uniform(0.005, 0.015, 2000))
    x = np.stack([t, 2 * t, 3 * t], axis=1)
    x[100:110] = np.nan
    new_t, out = resample.resample(x, t, 100.0)
    good = np.isfinite(out).all(axis=1)
    np.testing.assert_allclose(out[good, 0][3:-3], new_t[good][3:-3], atol=0.02)


def test_upsampling_slow_sources():
    t = np.arange(10) * 1.0
    new_t, out = resample.resample(t[:, None], t, 1.0)
    assert len(new_t) == 46
    np.testing.assert_allclose(out[:, 0], new_t, atol=1e-9)


@pytest.mark.parametrize("fps", RATES)
@pytest.mark.parametrize("frames", [4, 5, 31, 400])
def test_filter_is_scipys_sosfiltfilt_to_the_bit(fps, frames):
    """lowpass runs scipy's sosfilt with the steady state worked out once per filter
    (resample.sosfiltfilt): the values are signal.sosfiltfilt's, bit for bit."""
    from scipy import signal

    rng = np.random.default_rng(frames)
    x = np.cumsum(rng.normal(0, 1, (frames, 7)), axis=0) * 10.0 ** rng.integers(-3, 3, 7)
    sos, zi = resample._butter(resample.ORDER, resample.CUTOFF_HZ, fps)
    padlen = min(frames - 1, 3 * int(np.ceil(fps / resample.CUTOFF_HZ)))
    want = signal.sosfiltfilt(sos.copy(), x, axis=0, padtype="odd", padlen=padlen)
    got = resample.sosfiltfilt(sos, zi, x, padlen)
    assert got.shape == want.shape and got.view(np.uint64).tolist() == want.view(np.uint64).tolist()
    out = resample.lowpass(x.reshape(frames, 7, 1), fps)
    assert out.shape == (frames, 7, 1) and np.array_equal(out.reshape(frames, 7).view(np.uint64), want.view(np.uint64))
