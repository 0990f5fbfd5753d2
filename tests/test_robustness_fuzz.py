"""Property-based fuzzing of every parser: arbitrary bytes and mutations of good files (byte flips,
deletions, insertions, overwrites) must end in a Take or an AdapterError naming the file, never
another exception, within a few seconds.  ROBUSTNESS_EXAMPLES scales the example count (the report
script runs more)."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).parent))
import robustness_corpus as rc  # noqa: E402

from animgan.adapters.base import AdapterError, adapters  # noqa: E402

EXAMPLES = int(os.environ.get("ROBUSTNESS_EXAMPLES", "150"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
PER_EXAMPLE_S = 20

edits = st.lists(
    st.tuples(st.integers(0, 3), st.integers(0, 2**31), st.integers(0, 64), st.binary(min_size=1, max_size=24)),
    min_size=1,
    max_size=6,
)


@pytest.fixture(scope="module")
def seeds(tmp_path_factory) -> dict[str, Path]:
    """One short good file per adapter (1 s takes keep each example cheap)."""
    good = rc.write_small_corpus(tmp_path_factory.mktemp("fuzzseeds"), seconds=1.0, per_format=1)
    return {k: v[0] for k, v in good.items()}


def read_all(adapter: str, seed: Path, data: bytes) -> None:
    """Write `data` in place of `seed` (sidecars beside) and read it with the adapter's entry point."""
    with tempfile.TemporaryDirectory() as d:
        ((b, p),) = rc.materialise([rc.Bad("fuzz", str(seed), data, rc.suffix_of(seed))], Path(d))
        try:
            with rc.alarm(PER_EXAMPLE_S):
                list(adapters()[adapter].read(p))
        except AdapterError as e:
            assert str(p) in str(e), f"error does not name the file: {e}"


# every registered adapter, so a new one is fuzzed without editing this file; video (a decoder
# and pose models per example) and openpose (needs a trained lifter) have their own bad-file tests
ADAPTERS = sorted(set(adapters()) - {"video", "openpose"})


@pytest.mark.parametrize("adapter", ADAPTERS)
def test_mutated_good_file_never_crashes(adapter, seeds):
    if adapter not in seeds:
        pytest.skip(f"no sample writer output for {adapter}")
    seed = seeds[adapter]
    data = seed.read_bytes()

    @FUZZ
    @given(edits)
    def run(e):
        read_all(adapter, seed, rc.mutate(data, e))

    run()


@pytest.mark.parametrize("adapter", ADAPTERS)
def test_arbitrary_bytes_never_crash(adapter, seeds):
    if adapter not in seeds:
        pytest.skip(f"no sample writer output for {adapter}")
    seed = seeds[adapter]
    head = seed.read_bytes()[:64]  # sometimes keep the real start, so sniffing and headers pass

    @settings(FUZZ, max_examples=max(10, EXAMPLES // 2))
    @given(st.binary(max_size=4096), st.booleans())
    def run(blob, keep_head):
        read_all(adapter, seed, (head + blob) if keep_head else blob)

    run()


# Text-level parsers: many more examples are cheap here, and a crash shows the exact input.
@pytest.mark.parametrize(
    "fmt,module,error",
    [("bvh", "animgan.formats.bvh", "BvhFormatError"), ("ntu", "animgan.formats.ntu_skeleton", "NtuFormatError")],
)
def test_text_parser_fuzz(seeds, fmt, module, error):
    """formats.bvh.parse / formats.ntu_skeleton.parse on mutated text raise only their own format error."""
    import importlib

    mod = importlib.import_module(module)
    err = getattr(mod, error)
    text = seeds[fmt].read_text()

    @settings(FUZZ, max_examples=EXAMPLES * 2)
    @given(edits)
    def run(e):
        t = rc.mutate(text.encode(), e).decode("latin-1")
        try:
            with rc.alarm(PER_EXAMPLE_S):
                mod.parse(t)
        except err:
            pass

    run()


def test_mmm_parse_xml_fuzz(seeds):
    from animgan.adapters import mmm

    data = seeds["mmm"].read_bytes()

    @settings(FUZZ, max_examples=EXAMPLES * 2)
    @given(edits)
    def run(e):
        try:
            with rc.alarm(PER_EXAMPLE_S):
                mmm.parse_motion(mmm.parse_xml_bytes(rc.mutate(data, e), "fuzz.xml"))
        except (AdapterError, mmm.MmmFormatError):
            pass

    run()


def test_seeds_are_good(seeds):
    """The fuzz starts from files the adapters read (else it would only test refusals)."""
    for adapter, seed in seeds.items():
        takes = list(adapters()[adapter].read(seed))
        assert takes, adapter


def teardown_module(module):
    shutil.rmtree(Path(tempfile.gettempdir()) / "hypothesis-animgan", ignore_errors=True)
