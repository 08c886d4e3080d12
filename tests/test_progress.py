"""Progress a person can watch: the bar advances inside a single chunk, and segmenting changes nothing."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from smojax.studies.store import open_results

SWEEP = """
[config]
horizon = 2.0
[[axes]]
path = "task.k5"
values = [10.0, 20.0, 40.0, 80.0]
"""


def _sweep(tmp_path, name, *extra):
    env = dict(os.environ, TQDM_MININTERVAL="0")  # every update is written (a test reads them all)
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / name),
                        "--no-plot", *extra], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    return r


def test_bar_advances_within_a_single_chunk_and_results_do_not_change(tmp_path):
    (tmp_path / "s.toml").write_text(SWEEP)
    r = _sweep(tmp_path, "bar")
    shown = [int(p) for p in re.findall(r"(\d+)%\|", r.stderr)]
    inside = sorted({p for p in shown if 0 < p < 100})
    assert len(inside) >= 5, r.stderr[-2000:]  # 20 time segments of one chunk: the bar moves before the end
    assert shown[-1] == 100
    assert re.search(r"settings?/s", r.stderr) and "<" in r.stderr  # a rate and the time left
    quiet = _sweep(tmp_path, "quiet", "--quiet")
    assert "%|" not in quiet.stderr
    a, b = open_results(str(tmp_path / "bar")), open_results(str(tmp_path / "quiet"))
    for k in a.data_vars:
        np.testing.assert_array_equal(a[k].values, b[k].values)


def test_without_loop_emitters_a_chunk_runs_in_segments_with_or_without_progress(tmp_path, monkeypatch):
    """Where the default engine's batches run in chunks (a jaxlib without XLA's loop emitters),
    a run in one call and in segments differ in their last bits; the executor then segments
    every chunk, so that progress (and a Dask worker, which reports it) changes no result.
    Switched on here as such a jaxlib switches it (``codegen.in_fixed_chunks``)."""
    from smojax.engine import codegen, simulate
    from smojax.studies import executor
    from smojax.studies.plan import load

    (tmp_path / "s.toml").write_text(SWEEP.replace("horizon = 2.0", "horizon = 0.2"))
    sw = load(str(tmp_path / "s.toml"))
    rows = np.arange(4)
    one_call = executor.run_chunk(sw, rows, 4)  # this jaxlib's default: one call without progress

    def refused(*args, **kwargs):
        raise AssertionError("a chunk ran in one call")

    monkeypatch.setattr(codegen, "in_fixed_chunks", lambda c, e: c == "reproducible" and e == "reference")
    monkeypatch.setattr(executor, "compile_run", refused)
    simulate._cached.cache_clear()
    simulate._segmented.cache_clear()
    try:
        seen = []
        shown = executor.run_chunk(sw, rows, 4, on_progress=seen.append)
        quiet = executor.run_chunk(sw, rows, 4)
    finally:
        simulate._cached.cache_clear()
        simulate._segmented.cache_clear()
    assert len(seen) == 20 and sum(seen) == pytest.approx(4.0)  # 20 segments of 10 steps
    assert sorted(quiet) == sorted(one_call)
    for k in quiet:
        assert quiet[k].tobytes() == shown[k].tobytes(), k
        if codegen.loop_emitters():  # and the loop emitters give the run in one call the same bits
            assert quiet[k].tobytes() == one_call[k].tobytes(), k
