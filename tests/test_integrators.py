"""Empirical convergence order of each integrator against a fine reference (smooth setting)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax import scenario, simulate
from smojax.engine import codegen, step
from smojax.engine.integrators import INTEGRATORS

T = 0.2


def _smooth_params():
    """Analytic vector field: exponents 1, mu = 1, K = 50, no Coulomb friction."""
    p, _ = scenario("joint", horizon=T)
    return p._replace(
        smo=p.smo._replace(sigma1=jnp.asarray(1.0), mu=jnp.asarray(1.0), K=jnp.full(2, 50.0)),
        gains=p.gains.replace(joint=p.gains.joint._replace(sigma2=jnp.asarray(1.0), lam=jnp.asarray(1e-3))),
        unc=p.unc._replace(coulomb=jnp.zeros((2, 2))),
    )


@functools.lru_cache(maxsize=None)
def _final_q(integrator: str):
    """``q(n dt)`` of the joint scenario's closed loop, ``n`` steps of the engine's ``integrator``
    from its initial state: one program for every step size (``dt`` and ``n`` are traced), so a
    convergence study compiles once per integrator rather than once per step size."""
    _, cfg = scenario("joint", horizon=T, integrator=integrator)
    integ = INTEGRATORS[integrator]

    def run(p, dt, n):
        def body(k, x):
            t = k.astype(dt.dtype) * dt
            return integ(lambda tt, xx: step.vector_field(tt, xx, p, cfg), t, x, dt)[0]

        return jax.lax.fori_loop(0, n, body, step.init_state(p, cfg)).q

    run = codegen.jit(run, cfg.codegen)  # the engine's code generation

    return lambda p, dt, horizon=T: run(p, jnp.asarray(dt, jnp.float64), jnp.asarray(round(horizon / dt), jnp.int32))


@pytest.fixture(scope="module")
def reference():
    p = _smooth_params()
    return p, _final_q("rk4")(p, 1e-5)


def test_the_traced_step_size_loop_equals_simulate():
    """The convergence study's loop is the engine's step: simulate's final angles (to rounding:
    the two programs are compiled apart, one batched with its metrics, one not)."""
    p = _smooth_params()
    want = simulate(p, scenario("joint", horizon=T, integrator="euler", dt=2e-3)[1]).final.q
    np.testing.assert_allclose(np.asarray(_final_q("euler")(p, 2e-3)), np.asarray(want), rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    "integrator,dts,order",
    [
        ("euler", [2e-3, 1e-3, 5e-4], 1.0),
        ("semi_implicit", [2e-3, 1e-3, 5e-4], 1.0),
        ("rk4", [5e-3, 2.5e-3, 1.25e-3], 4.0),
    ],
)
def test_convergence_order(reference, integrator, dts, order):
    p, ref = reference
    errs = [float(jnp.max(jnp.abs(_final_q(integrator)(p, dt) - ref))) for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - order) < 0.3, (errs, slope)


def test_semi_implicit_is_stable_where_explicit_schemes_are_not():
    """At the paper's gains and dt = 2 ms, only the semi-implicit scheme stays ok and accurate."""
    res = {}
    for integ in ("semi_implicit", "euler", "rk4"):
        p, cfg = scenario("joint", integrator=integ, dt=2e-3, horizon=5.0)
        r = simulate(p, cfg)
        res[integ] = (int(r.status), float(r.metrics.e_final_rad))
    assert res["semi_implicit"][0] == 0 and res["semi_implicit"][1] < 1e-3
    for integ in ("euler", "rk4"):
        assert res[integ][0] != 0 or res[integ][1] > 1e-3, res


@pytest.mark.parametrize("engine", ["reference", "components"])
def test_rk4_traces_its_vector_field_once(monkeypatch, engine):
    """The four stages evaluate one trace of the vector field (the compiled program is the same;
    building it is not four traces of the vector field's Python)."""
    import jax

    from smojax.engine import components, step
    from smojax.engine.simulate import run

    mod = step if engine == "reference" else components
    calls, vf = [], mod.vector_field
    monkeypatch.setattr(mod, "vector_field", lambda *a, **k: (calls.append(1), vf(*a, **k))[1])
    p, cfg = scenario("joint", horizon=0.002, dt=1e-4, integrator="rk4", engine=engine)
    jax.make_jaxpr(lambda q: run(q, cfg))(p)
    assert len(calls) == 1
