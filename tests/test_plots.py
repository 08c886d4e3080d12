"""Figures draw what the data hold: a long line's envelope keeps every bucket's extremes, and a
region map marks which side of its boundary lies inside."""

import matplotlib
import pytest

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


def _region_dataset(err, log_y=False):
    """A two-axis sweep's results: every setting ok and settled, ``eps_ss_mm`` = ``err``."""
    import xarray as xr

    nx, ny = err.shape
    xv = np.linspace(0.1, 10.0, nx)
    yv = np.logspace(0.0, 2.0, ny) if log_y else np.linspace(1.0, 100.0, ny)
    dims = ("a", "b")
    return xr.Dataset(
        {"eps_ss_mm": (dims, err), "t_settle_s": (dims, np.ones_like(err)),
         "status": (dims, np.zeros(err.shape, np.int32))},
        coords={"ka": (("a",), xv, {"log": 0}), "kb": (("b",), yv, {"log": int(log_y)})})


_RULE = {"t_max_s": 3.0, "err_metric": "eps_ss_mm", "err_max": 0.5}


def _bilinear(z, xv, yv, x, y):
    """``z`` (on the grid ``xv`` x ``yv``) interpolated at ``(x, y)``, piecewise linear in the
    data coordinates along each axis, as the contour lines are."""
    i = np.interp(x, xv, np.arange(len(xv)))
    j = np.interp(y, yv, np.arange(len(yv)))
    i0, j0 = min(int(i), len(xv) - 2), min(int(j), len(yv) - 2)
    fi, fj = i - i0, j - j0
    return ((1 - fi) * (1 - fj) * z[i0, j0] + fi * (1 - fj) * z[i0 + 1, j0]
            + (1 - fi) * fj * z[i0, j0 + 1] + fi * fj * z[i0 + 1, j0 + 1])


@pytest.mark.parametrize("shape", ["corner", "blob", "hole"])
def test_the_region_boundary_has_its_ticks_on_the_inner_side(shape):
    """The contour of the region is drawn with ticks on its left, as one walks along it; each of
    its segments must have the region on that side (more of the region 3 px to its left than
    3 px to its right), whatever the region's shape, on linear and log axes."""
    u, v = np.meshgrid(np.linspace(0, 1, 14), np.linspace(0, 1, 11), indexing="ij")
    r2 = (u - 0.5) ** 2 + (v - 0.5) ** 2
    err = {"corner": u + v, "blob": 4 * r2, "hole": 0.6 - r2}[shape]  # inside: err <= 0.5
    inside = (err <= 0.5).astype(float)
    for log_y in (False, True):
        ds = _region_dataset(err, log_y)
        fig = plots.fig_region(ds, "eps_ss_mm", "a", "b", region=_RULE)
        ax = fig.axes[0]
        (cs,) = [c for c in ax.collections if hasattr(c, "levels")]
        (effect,) = cs.get_path_effects()
        assert effect._angle == plots._TICKS_INSIDE > 0  # ticks to the left of the direction of travel
        to_px, to_data = ax.transData.transform, ax.transData.inverted().transform
        xv, yv = ds.ka.values, ds.kb.values
        n_segments = 0
        for path in cs.get_paths():
            p = to_px(path.vertices)
            for a, b in zip(p[:-1], p[1:]):
                d = b - a
                if np.hypot(*d) < 1e-6:
                    continue
                left = np.array([-d[1], d[0]]) / np.hypot(*d)
                mid = 0.5 * (a + b)
                on_left = _bilinear(inside, xv, yv, *to_data(mid + 3.0 * left))
                on_right = _bilinear(inside, xv, yv, *to_data(mid - 3.0 * left))
                assert on_left > on_right, (shape, log_y, a, b)
                n_segments += 1
        assert n_segments > 10
        labels = ax.get_legend_handles_labels()[1]
        assert "region (ticks inside): settles < 3 s, eps_ss_mm < 0.5" in labels
        plt.close(fig)


def test_a_map_without_a_boundary_says_how_much_of_it_lies_inside():
    for err, where in ((np.zeros((4, 3)), "every cell"), (np.ones((4, 3)), "no cell"),
                       (np.array([[0.0], [1.0], [0.0], [1.0]]), "2 of 4 cells")):
        fig = plots.fig_region(_region_dataset(err), "eps_ss_mm", "a", "b", region=_RULE)
        ax = fig.axes[0]
        assert not [c for c in ax.collections if hasattr(c, "levels")]
        assert f"region: settles < 3 s, eps_ss_mm < 0.5 ({where} of this map)" in ax.get_legend_handles_labels()[1]
        plt.close(fig)
