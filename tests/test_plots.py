"""Figures draw what the data hold: a long line's envelope keeps every bucket's extremes."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from smojax.studies import plots  # noqa: E402


def test_short_lines_are_drawn_as_they_are():
    t = np.linspace(0.0, 1.0, 50)
    y = np.sin(t)
    tt, yy = plots.envelope(t, y, max_points=50)
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(yy, y)


def test_envelope_keeps_both_ends_and_each_buckets_extremes():
    rng = np.random.default_rng(3)
    n, m = 10_007, 400  # buckets of 51 samples (the last one partial)
    t = np.arange(n) * 1e-3
    y = np.sin(3 * t) + 0.05 * rng.standard_normal(n)  # a chattering signal
    tt, yy = plots.envelope(t, y, max_points=m)
    assert len(tt) <= m + 2 and tt[0] == t[0] and tt[-1] == t[-1]
    assert np.all(np.diff(tt) >= 0)  # in time order
    idx = np.searchsorted(t, tt)
    np.testing.assert_array_equal(y[idx], yy)  # a subsequence of the samples
    width = -(-n // (m // 2))
    for start in range(0, n, width):
        inside = (idx >= start) & (idx < start + width)
        assert yy[inside].min() == y[start:start + width].min()
        assert yy[inside].max() == y[start:start + width].max()


def test_envelope_keeps_gaps():
    t = np.arange(9000.0)
    y = np.cos(t / 500.0)
    y[3000:4000] = np.nan  # e.g. a run that stopped
    tt, yy = plots.envelope(t, y, max_points=100)
    assert np.isnan(yy).any()
    assert np.nanmin(yy) == np.nanmin(y) and np.nanmax(yy) == np.nanmax(y)
    assert not np.isnan(yy[(tt < 2900) | (tt > 4100)]).any()


def test_a_figure_of_a_long_run_draws_the_envelope():
    n = 3 * plots.MAX_POINTS
    rng = np.random.default_rng(0)
    t = np.arange(n) * 1e-3
    leaf = lambda: np.sin(t)[:, None, None] + 1e-3 * rng.standard_normal((n, 2, 2))  # noqa: E731
    tr = {"t": t, "q": leaf(), "qd": leaf(), "e": leaf()}
    fig = plots.fig_joint(tr)
    line = fig.axes[0].get_lines()[0]  # local robot, joint 1
    y = line.get_ydata()
    assert len(y) <= plots.MAX_POINTS + 2
    assert y.min() == tr["q"][:, 0, 0].min() and y.max() == tr["q"][:, 0, 0].max()
    plt.close(fig)
