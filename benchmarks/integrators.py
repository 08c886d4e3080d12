"""Stability limit and empirical convergence order of each integrator at the paper's gains.

Usage::

    python benchmarks/integrators.py [--json FILE]

Stability: the largest ``dt`` of a grid for which the 4.1 joint scenario (20 s)
and the S1 task scenario (10 s) end with status ok and their final error below
the settling band. Order: the error of ``q`` at ``t = T`` against an RK4 reference
with ``dt = 1e-5`` s, for halving steps; the order is the slope of
``log(error)`` vs ``log(dt)``. Two settings: the paper's (non-smooth: ``[x]^a``
with ``a < 1`` and a sharp smooth sign) and a smooth one (all exponents 1,
``mu = 1``, no Coulomb friction), where the schemes' nominal orders should appear.
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from smojax.engine.scenarios import scenario  # noqa: E402
from smojax.engine.simulate import simulate  # noqa: E402

DTS = [1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2]


def stable_limit(name: str, integrator: str) -> float:
    best = 0.0
    for dt in DTS:
        p, cfg = scenario(name, integrator=integrator, dt=dt)
        r = simulate(p, cfg)
        m = r.metrics
        err = float(m.e_final_rad) if name == "joint" else float(m.eps_final_mm)
        band = 1e-3 if name == "joint" else 1.0
        if int(r.status) == 0 and err < band:
            best = dt
        else:
            break
    return best


def smooth(p):
    """All exponents 1, mu = 1, K = 50, no Coulomb friction: an analytic vector field."""
    return p._replace(
        smo=p.smo._replace(sigma1=jnp.asarray(1.0), mu=jnp.asarray(1.0), K=jnp.full(2, 50.0)),
        gains=p.gains.replace(joint=p.gains.joint._replace(sigma2=jnp.asarray(1.0), lam=jnp.asarray(1e-3))),
        unc=p.unc._replace(coulomb=jnp.zeros((2, 2))),
    )


def order(integrator: str, smooth_setting: bool, T: float = 0.2):
    p, cfg0 = scenario("joint", horizon=T)
    if smooth_setting:
        p = smooth(p)
    ref = simulate(p, scenario("joint", horizon=T, integrator="rk4", dt=1e-5)[1]).final.q
    dts = [4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4] if smooth_setting or integrator == "semi_implicit" else [1e-4, 5e-5, 2.5e-5]
    if integrator == "rk4" and smooth_setting:
        dts = [1e-2, 5e-3, 2.5e-3, 1.25e-3]
    errs = []
    for dt in dts:
        _, cfg = scenario("joint", horizon=T, integrator=integrator, dt=dt)
        errs.append(float(jnp.max(jnp.abs(simulate(p, cfg).final.q - ref))))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    return dts, errs, float(slope)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="write the records to this file")
    args = ap.parse_args()
    records = []
    for integ in ("euler", "rk4", "semi_implicit"):
        t0 = time.perf_counter()
        lim_j = stable_limit("joint", integ)
        lim_t = stable_limit("s1", integ)
        _, e_p, o_p = order(integ, False)
        _, e_s, o_s = order(integ, True)
        rec = dict(
            integrator=integ,
            stable_dt_joint_s=lim_j,
            stable_dt_task_s=lim_t,
            order_paper=o_p,
            order_smooth=o_s,
            wall_s=time.perf_counter() - t0,
        )
        records.append(rec)
        print(
            f"{integ:14s} stable dt: joint {lim_j:.0e} s, task {lim_t:.0e} s;"
            f" order: paper setting {o_p:.2f}, smooth setting {o_s:.2f}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f, indent=2)


if __name__ == "__main__":
    main()
