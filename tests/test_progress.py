"""Progress a person can watch: the bar advances inside a single chunk, and segmenting changes nothing."""

import os
import re
import subprocess
import sys

import numpy as np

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
