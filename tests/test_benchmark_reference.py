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
