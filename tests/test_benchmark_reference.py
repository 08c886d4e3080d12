"""The benchmarks compare smojax with hand-written versions of the same step; those must
stay the same mathematics, or the timings compare different work."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

import _reference as ref  # noqa: E402
import ceiling  # noqa: E402
import throughput  # noqa: E402

from smojax import scenario  # noqa: E402


def test_numpy_reference_matches_smojax_for_each_integrator():
    err = throughput.check_reference()
    assert set(err) == {"semi_implicit", "euler", "rk4"}
    assert all(v < 1e-12 for v in err.values()), err


@pytest.mark.parametrize("scheme", sorted(ref.SCHEMES.values()))
def test_reference_traced_with_jax_numpy_equals_numpy(scheme):
    import jax
    import jax.numpy as jnp

    p, _ = scenario("joint")
    P = ref.params_from(p)
    s0 = ref.initial_state(p, 3)
    want = ref.run_numpy(P, s0, 1e-4, 50, scheme)
    m = ceiling._jax_reference(pow_explog=False)
    with jax.numpy_dtype_promotion("standard"):  # the hand-written step multiplies by booleans
        Pj = tuple(jnp.asarray(x) for x in P)
        one = lambda t, s: m.step(t, 1e-4, scheme, Pj, s)  # noqa: E731
        if scheme == ref.SCHEMES["rk4"]:
            # XLA takes ~18 s to compile RK4's four stages as one program and ~1 s for one
            # stage: the stages run compiled, their combination operation by operation
            m._pair_rate = jax.jit(m._pair_rate)
        else:
            one = jax.jit(one)
        got = tuple(jnp.asarray(x) for x in s0)
        for k in range(50):
            got = one(k * 1e-4, got)
    np.testing.assert_allclose(np.stack(got), np.stack(want), rtol=0, atol=1e-12)


@pytest.mark.parametrize("poly", [False, True])
def test_carried_trig_and_explog_variant_is_the_same_step(poly):
    """``xla_scalar_tuned`` may reorder floating point, not change the mathematics; with
    ``poly`` (``[...,poly]``) it runs smojax's vectorisable sines, cosines and logarithm."""
    import jax
    import jax.numpy as jnp

    from smojax import _elementary

    p, _ = scenario("joint")
    P = tuple(jnp.asarray(x) for x in ref.params_from(p))
    s = tuple(jnp.asarray(x) for x in ref.initial_state(p, 2))
    m = ceiling._jax_reference(pow_explog=True, poly=poly)
    qa1, qa2, wa1, wa2, da1, da2, qb1, qb2, wb1, wb2, db1, db2 = s
    if poly:
        (s1, c1), (s2, c2) = (_elementary.sincos(x, "vectorised") for x in (qa1, qa2))
        trig = (c1, s1, c2, s2)
    else:
        trig = (jnp.cos(qa1), jnp.sin(qa1), jnp.cos(qa2), jnp.sin(qa2))
    for f in (m.np.sin, m.np.log):  # XLA's functions, or polynomials without them
        assert (" sin " in str(jax.make_jaxpr(f)(qa1)) or " log " in str(jax.make_jaxpr(f)(qa1))) != poly
    with jax.numpy_dtype_promotion("standard"):
        got = m._semi_implicit(0.0, 1e-3, P, 0, qa1, qa2, wa1, wa2, qb1, qb2, wb1, wb2, da1, da2, trig)
    want = ref._semi_implicit(0.0, 1e-3, tuple(np.asarray(x) for x in P), 0, *[np.asarray(x) for x in
                      (qa1, qa2, wa1, wa2, qb1, qb2, wb1, wb2, da1, da2)])
    np.testing.assert_allclose(np.stack(got), np.stack(want), rtol=1e-13, atol=1e-15)


def test_carried_trig_variant_in_the_robot_stacked_layout_is_the_same_step():
    """``xla_scalar_tuned[2B]``: both robots on a leading axis, own sines carried."""
    import jax
    import jax.numpy as jnp

    p, _ = scenario("joint")
    B = 3
    P = tuple(jnp.broadcast_to(jnp.asarray(x)[:, None], (2, B)) for x in ref.params_from(p))
    s = [jnp.asarray(x) for x in ref.initial_state(p, B)]
    S = [jnp.stack([s[i], s[i + 6]], 0) for i in range(6)]
    m = ceiling._jax_reference(pow_explog=True)
    q1, q2, w1, w2, d1, d2 = S
    o = lambda x: x[::-1]  # noqa: E731
    trig = (jnp.cos(q1), jnp.sin(q1), jnp.cos(q2), jnp.sin(q2))
    with jax.numpy_dtype_promotion("standard"):
        got = m._semi_implicit(0.0, 1e-3, P, slice(None), q1, q2, w1, w2, o(q1), o(q2), o(w1), o(w2), d1, d2, trig)
    Pn = tuple(np.asarray(x) for x in ref.params_from(p))
    for r in (0, 1):
        sn = [np.asarray(x) for x in ref.initial_state(p, B)]
        own, oth = sn[6 * r:6 * r + 6], sn[6 * (1 - r):6 * (1 - r) + 6]
        want = ref._semi_implicit(0.0, 1e-3, Pn, r, own[0], own[1], own[2], own[3], oth[0], oth[1], oth[2], oth[3],
                                  own[4], own[5])
        np.testing.assert_allclose(np.stack([g[r] for g in got]), np.stack(want), rtol=1e-13, atol=1e-15)


def test_robot_lanes_by_vmap_and_all_gather_run_the_robot_stacked_step():
    """``xla_scalar_tuned[2Bv]`` (one robot's code ``vmap``-ped over a named robot axis, the
    other robot's values by ``all_gather``) runs the same steps as ``[2B]`` (explicit reversal)."""
    import jax

    for shared in (False, True):
        runs = [ceiling.scalar_program(3, np.float64, 7, layout, tuned=True, shared=shared, poly=True)
                for layout in ("2B", "2Bv")]
        with jax.numpy_dtype_promotion("standard"):  # the hand-written step mixes Python floats and masks
            (s_2b, tr_2b), (s_v, tr_v) = (jax.block_until_ready(f(*args)) for f, args in runs)
        np.testing.assert_allclose(np.stack(s_v), np.stack(s_2b), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(np.stack(tr_v), np.stack(tr_2b), rtol=1e-13, atol=1e-15)
        assert not np.allclose(np.stack(s_2b)[:, 0], np.stack(s_2b)[:, 1])  # the robots differ: the exchange is tested


def test_robot_lanes_need_the_carried_sines():
    with pytest.raises(ValueError, match="'2Bv'.*tuned=True"):
        ceiling.scalar_program(3, np.float64, 2, "2Bv")


def test_the_readme_table_and_ratios_come_from_the_records():
    """``benchmarks/table.py``: rates as ``1.2e6``, a dash where a row has no batch, and the
    fastest smojax row's ratio to the references of the same dtype and batch."""
    import table

    rec = lambda impl, b, rate, dev=None, dtype="float64": dict(  # noqa: E731
        impl=impl, batch=b, dtype=dtype, integrator="semi_implicit", setting_steps_per_s=rate,
        **({} if dev is None else {"devices": dev}))
    records = [rec("smojax", 1, 8.2e4, 1), rec("smojax", 64, 8.3e5, 1), rec("smojax", 64, 1.0e6, 2),
               rec("smojax_components", 64, 1.4e6, 1), rec("smojax_components_shared", 64, 2.2e6, 1),
               rec("numpy", 1, 3.0e3), rec("numpy", 64, 1.1e5), rec("numba", 64, 5.5e5),
               rec("numpy", 64, 1.0e5, dtype="float32")]
    lines = table.table(records).splitlines()
    assert lines[0] == "| dtype, integrator | impl | B = 1 | B = 64 |"
    assert "| f64, semi-implicit | default engine, 1 device | 8.2e4 | 8.3e5 |" in lines
    assert "| f64, semi-implicit | default engine, 2 devices | - | 1.0e6 |" in lines
    assert "| f64, semi-implicit | numba (parallel) | - | 5.5e5 |" in lines
    assert not any("components, 2 devices" in x for x in lines)  # no such records: no row
    out = table.ratios(records).splitlines()
    assert out[1].startswith("f64 B = 64: fastest smojax_components_shared on 1 device(s) 2.2e+06, 20.00x numpy, 4.00x numba")
    assert "every parameter repeated 12.73x numpy, 2.55x numba" in out[1]
    assert not any(x.startswith("f32") for x in out)  # no smojax row in float32


def _settings_for_the_bookkeeping(B=3):
    """Three settings of the joint workload: far from synchronised, close to it (settles within
    the run), and one starting at 250 rad/s (diverged at the first step)."""
    rng = np.random.default_rng(0)
    p, _ = scenario("joint")
    s = [np.asarray(x) for x in ref.initial_state(p, B)]
    q1, q2, w1, w2 = (np.stack([s[i], s[i + 6]], 0) for i in range(4))
    q1, q2 = q1 + rng.normal(0, 0.05, q1.shape), q2 + rng.normal(0, 0.05, q2.shape)
    w1, w2 = w1 + rng.normal(0, 0.1, w1.shape), w2 + rng.normal(0, 0.1, w2.shape)
    q1[1, 1], q2[1, 1], w1[:, 1], w2[:, 1] = q1[0, 1] + 2e-3, q2[0, 1] - 1e-3, 0.0, 0.0
    w1[0, 2] = 250.0
    return q1, q2, w1, w2


def test_the_bookkeeping_written_by_hand_is_smojax_s():
    """``benchmarks/bookkeeping.py``'s ``by hand`` rows time the ceiling's step with smojax's
    metrics and status test written out; they must be the same metrics and status, or the rows
    compare different work. 300 steps, observer metrics from t = 0.05 s: the second setting
    settles, the third diverges at once."""
    import jax
    import jax.numpy as jnp

    import _reference_bookkeeping as hand

    from smojax import batch_axes, broadcast_params, simulate_batch
    from smojax.engine.axes import take_shared

    B, n, t_obs = 3, 300, 0.05
    q1, q2, w1, w2 = _settings_for_the_bookkeeping(B)
    with jax.numpy_dtype_promotion("standard"):  # the hand-written step multiplies by booleans
        f, (S, P, K, bands) = hand.program(B, np.float64, n)
        S = tuple(jnp.asarray(x) for x in (q1, q2, w1, w2, w1, w2))
        st, xh, acc, e0, status, t_fail = f(S, P, K, bands._replace(t_obs=jnp.asarray(t_obs)))
        got = hand.metrics(acc, e0)
        for hold in ((), ("step", "status", "metrics")):  # what is held changes no arithmetic
            g, args = hand.program(B, np.float64, n, hold=hold)
            other = g(S, *args[1:3], bands._replace(t_obs=jnp.asarray(t_obs)))
            np.testing.assert_allclose(np.stack(other[0]), np.stack(st), rtol=0, atol=1e-12)
        g, args = hand.program(B, np.float64, n, layout="B")  # one array per robot: the same run
        lay = g(tuple((x[0], x[1]) for x in S), *args[1:3], bands._replace(t_obs=jnp.asarray(t_obs)))
        np.testing.assert_allclose(np.stack([np.stack(x) for x in lay[0]]), np.stack(st), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(lay[4]), np.asarray(status))
        for a, b in zip(hand.metrics(lay[2], lay[3]), got):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-12)
    p, cfg = scenario("joint", horizon=n * 1e-3, dt=1e-3, integrator="semi_implicit", plant_errors=False,
                      saturation=False, engine="components")
    p = p._replace(bands=p.bands._replace(t_obs=jnp.asarray(t_obs)))
    pair = lambda a, b: np.stack([np.stack([a[0], b[0]], -1), np.stack([a[1], b[1]], -1)], 1)  # noqa: E731
    bp = broadcast_params(p, B)
    bp = bp._replace(init=bp.init._replace(q0=jnp.asarray(pair(q1, q2)), qd0=jnp.asarray(pair(w1, w2))))
    in_axes = batch_axes(p, ("init.q0", "init.qd0"))
    want = simulate_batch(take_shared(bp, in_axes), cfg, in_axes=in_axes)
    np.testing.assert_array_equal(np.asarray(status), np.asarray(want.status))
    assert list(np.asarray(status)) == [0, 0, 2]
    np.testing.assert_array_equal(np.asarray(t_fail), np.asarray(want.t_fail))
    np.testing.assert_allclose(np.stack([np.asarray(st[0]).T, np.asarray(st[1]).T], -1), np.asarray(want.final.q),
                               rtol=0, atol=1e-10)
    for k in got._fields:
        a, b = np.asarray(getattr(got, k)), np.asarray(getattr(want.metrics, k))
        np.testing.assert_array_equal(np.isfinite(a), np.isfinite(b), err_msg=k)
        if k.startswith("t_settle"):  # to the time step
            np.testing.assert_array_equal(a, b, err_msg=k)
        np.testing.assert_allclose(a[np.isfinite(b)], b[np.isfinite(b)], rtol=1e-6, atol=1e-12, err_msg=k)
    assert np.isfinite(np.asarray(want.metrics.t_settle_s)[1]) and np.asarray(want.metrics.obs_err_max_Nm)[0] > 0


def test_the_bookkeeping_by_hand_names_its_stages_and_layouts():
    import _reference_bookkeeping as hand

    with pytest.raises(ValueError, match="hold=.*'metric'.*allowed.*'step', 'status', 'metrics'"):
        hand.program(2, np.float64, 4, hold=("metric",))
    with pytest.raises(ValueError, match="layout='B2'.*allowed.*'2B', 'B'"):
        hand.program(2, np.float64, 4, layout="B2")
