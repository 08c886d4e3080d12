import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax._math import apow_gain, phi, phi_prime, spow, ssign, ssign_gain


def test_spow_is_sign_preserving_and_nan_free():
    x = jnp.array([-2.0, -1e-300, 0.0, 1e-300, 3.0])
    a = 17.0 / 23.0
    y = spow(x, a)
    assert np.all(np.isfinite(y))
    np.testing.assert_allclose(y, np.sign(x) * np.abs(x) ** a, rtol=1e-14)
    # the naive power is NaN for negative bases
    assert np.isnan(float(jnp.power(-2.0, a)))


def test_spow_gradient_finite_everywhere():
    g = jax.vmap(jax.grad(lambda x: spow(x, 17.0 / 47.0)))(jnp.array([-1.0, -1e-8, 0.0, 1e-8, 2.0]))
    assert np.all(np.isfinite(g))
    assert float(g[2]) == 0.0
    np.testing.assert_allclose(g[-1], 17.0 / 47.0 * 2.0 ** (17.0 / 47.0 - 1.0), rtol=1e-12)
    ga = jax.grad(lambda a: spow(jnp.asarray(0.0), a))(0.5)
    assert np.isfinite(ga)


@pytest.mark.parametrize("sigma,lam", [(17 / 47, 0.01), (3 / 5, 0.1), (0.9, 1.0)])
def test_phi_is_c1_at_lambda_and_matches_eq27(sigma, lam):
    for side in (-1.0, 1.0):
        xs = side * lam * np.array([1 - 1e-9, 1 + 1e-9])
        v = phi(jnp.asarray(xs), sigma, lam)
        d = phi_prime(jnp.asarray(xs), sigma, lam)
        np.testing.assert_allclose(v[0], v[1], atol=1e-8 * lam**sigma)
        np.testing.assert_allclose(d[0], d[1], rtol=1e-6)
    x = jnp.linspace(-3 * lam, 3 * lam, 101)
    auto = jax.vmap(jax.grad(lambda z: phi(z, sigma, lam)))(x)
    np.testing.assert_allclose(auto, phi_prime(x, sigma, lam), rtol=1e-10, atol=1e-12)
    big = jnp.array([-5 * lam, 7 * lam])
    np.testing.assert_allclose(phi(big, sigma, lam), spow(big, sigma), rtol=1e-14)


def test_phi_is_odd_and_monotone():
    x = jnp.linspace(-1, 1, 2001)
    y = phi(x, 17 / 47, 0.05)
    np.testing.assert_allclose(y, -phi(-x, 17 / 47, 0.05), atol=1e-15)
    assert np.all(np.diff(np.asarray(y)) > 0)


def test_frozen_gains_reproduce_the_terms():
    x = jnp.array([-0.3, -1e-5, 1e-7, 2.0])
    np.testing.assert_allclose(apow_gain(x, 0.6, 1e-30) * x, spow(x, 0.6), rtol=1e-13)
    np.testing.assert_allclose(ssign_gain(x, 1e-3, False, 1e-30) * x, ssign(x, 1e-3), rtol=1e-13)
    np.testing.assert_allclose(ssign_gain(x, 1e-3, True, 1e-30) * x, ssign(x, 1e-3, True), rtol=1e-13)
