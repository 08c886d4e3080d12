"""The tuning job: [tune] validation, robust objectives, checkpointed gradients, outputs, include."""

import json
import os
import re
import subprocess
import sys
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax import scenario
from smojax.studies import plan
from smojax.engine import gradients as tune
from smojax.studies import tuning as tune_job
from smojax.studies.files import ConfigError
from smojax.engine.metrics import Metrics
from smojax.engine.simulate import _segmentation, scan_checkpointed

ROOT = os.path.dirname(os.path.dirname(__file__))

SMALL = """
[sweep]
name = "tiny_tune"
scenario = "joint"
seed = 3
[config]
integrator = "euler"
dt = 5e-4
horizon = 0.5
[[axes]]
path = "unc.rel_H"
name = "rel_H"
group = "sample"
random = { dist = "uniform", low = -0.2, high = 0.2, n = 2 }
[tune]
steps = 3
restarts = 2
learning_rate = 0.1
[tune.objective]
itae_joint_rad_s2 = 1.0
t_out_smooth_s = 1.0
[tune.constraints]
tau_peak_Nm = { max = 500.0 }
[[tune.trainable]]
path = "joint.k1"
[[tune.trainable]]
path = "joint.sigma2"
lo = 0.2
hi = 0.95
[tune.validation]
n = 3
seed = 11
"""


def _write(tmp_path, text, name="t.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("n", [1, 7, 97, 250, 251, 20000, 20011])
def test_segments_cover_the_horizon_without_a_remainder_where_a_divisor_allows(n):
    seg, outer, rest = _segmentation(n)
    assert seg * outer + rest == n and 0 <= rest < seg
    root = n ** 0.5
    near = [d for d in range(1, n + 1) if n % d == 0 and root / 2 <= d <= 2 * root]
    assert (rest == 0) == bool(near)  # a remainder loop only where no divisor is within 2x of sqrt(n)
    assert seg + outer <= 2.5 * root + 1  # the tape stays O(sqrt(n))
    if any(d <= root for d in near):
        assert seg <= root  # the shorter segment (the tape is mostly a segment's step residuals)


@pytest.mark.parametrize("indexed", [False, True])
@pytest.mark.parametrize("n", [7, 12, 97])  # remainder, even segments, a prime
def test_scan_checkpointed_equals_the_plain_scan_for_any_step_count(n, indexed):
    seg = _segmentation(n)[0]

    def body(c, i):
        k, x = c
        if indexed:  # the index within the segment
            x = x + jnp.where(k % seg == i, 1e-3 * i.astype(x.dtype), jnp.nan)
        return (k + 1, x + 0.05 * jnp.sin(x) * x[::-1]), None

    def plain(x):
        return jax.lax.scan(body, (jnp.int32(0), x), jnp.arange(n, dtype=jnp.int32) % seg if indexed else None, length=n)[0][1].sum()

    def ckpt(x):
        return scan_checkpointed(body, (jnp.int32(0), x), n, indexed)[1].sum()

    x0 = jnp.asarray([0.3, -1.2])
    (v1, g1), (v2, g2) = jax.value_and_grad(plain)(x0), jax.value_and_grad(ckpt)(x0)
    assert float(v1) != float(jnp.sum(x0))  # the loop moved the state
    np.testing.assert_allclose(float(v2), float(v1), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(g2), np.asarray(g1), rtol=1e-13)


def test_checkpointed_scan_equals_the_plain_scan_in_value_and_gradient():
    p, cfg = scenario("s1", horizon=0.05, dt=2e-4)  # 250 steps: 25 segments of 10 (a remainder: above)
    ts = (tune.Trainable("task.k5"),)
    u = jnp.asarray(tune.initial_u(p, ts))
    plain = tune.make_loss(p, cfg, ts, {"iae_task_mm_s": 1.0}, remat=False)
    ckpt = tune.make_loss(p, cfg, ts, {"iae_task_mm_s": 1.0}, remat=True)
    v1, g1 = jax.jit(jax.value_and_grad(plain))(u)  # jitted, as the tuning loop runs them
    v2, g2 = jax.jit(jax.value_and_grad(ckpt))(u)
    np.testing.assert_allclose(float(v1), float(v2), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g2), rtol=1e-10)


def test_cvar_is_the_mean_of_the_worst_fraction():
    v = jnp.asarray([1.0, 5.0, 2.0, 4.0, 3.0, 0.0, 9.0, 7.0])
    assert float(tune.risk_measure(v, "mean")) == pytest.approx(31 / 8)
    assert float(tune.risk_measure(v, "cvar", 0.25)) == pytest.approx(8.0)  # worst 2 of 8
    assert float(tune.risk_measure(v, "cvar", 0.3)) == pytest.approx((9 + 7 + 5) / 3)  # ceil(2.4) = 3
    g = jax.grad(lambda x: tune.risk_measure(x, "cvar", 0.25))(v)
    np.testing.assert_allclose(np.asarray(g), [0, 0, 0, 0, 0, 0, 0.5, 0.5])


def test_constraint_penalty_is_quadratic_beyond_the_limit():
    z = Metrics(*([jnp.asarray(0.0)] * len(Metrics._fields)))
    f = tune.objective({"iae_task_mm_s": 2.0}, {"tau_peak_Nm": (100.0, 10.0)})
    assert float(f(z._replace(iae_task_mm_s=1.5, tau_peak_Nm=90.0))) == pytest.approx(3.0)
    assert float(f(z._replace(iae_task_mm_s=1.5, tau_peak_Nm=120.0))) == pytest.approx(3.0 + 10 * 0.2**2)
    with pytest.raises(ValueError, match="differentiable"):
        tune.objective({"t_settle_s": 1.0})


def test_nearest_odd_fraction():
    assert tune.nearest_odd_fraction(0.36, 15) == Fraction(5, 13)
    assert tune.nearest_odd_fraction(17 / 23, 23) == Fraction(17, 23)
    for x in np.linspace(0.05, 0.95, 19):
        f = tune.nearest_odd_fraction(float(x), 15)
        assert f.numerator % 2 == 1 and f.denominator % 2 == 1 and f.denominator <= 15 and 0 < f < 1
        best = min((Fraction(p, q) for q in range(3, 16, 2) for p in range(1, q, 2)), key=lambda g: abs(float(g) - x))
        assert abs(float(f) - x) == pytest.approx(abs(float(best) - x))


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("steps = 3", "steps = 0", "tune.steps: got 0; must be > 0"),
        ("restarts = 2", 'restarts = 2\noptimiser = "adam"', "did you mean 'optimizer'"),
        ("restarts = 2", 'restarts = 2\noptimizer = "adamm"', "tune.optimizer: got 'adamm'"),
        ("restarts = 2", 'restarts = 2\nrisk = "var"', "tune.risk: got 'var'; allowed: mean, cvar"),
        ("restarts = 2", 'restarts = 2\nmode = "backward"', "tune.mode: got 'backward'"),
        ("[tune.objective]\nitae_joint_rad_s2 = 1.0\nt_out_smooth_s = 1.0\n", "", "tune.objective: got None"),
        ('t_out_smooth_s = 1.0', 't_settle_s = 1.0', "tune.objective.t_settle_s: got 1.0; not a differentiable metric"),
        ('path = "joint.k1"', 'path = "joint.k9"', "unknown parameter"),
        ('path = "joint.k1"', 'path = "unc.rel_H"', "is also a swept axis"),
        ('path = "joint.k1"', 'path = "robot.m1"', "trainable leaves are controller/observer gains"),
        ('lo = 0.2', 'lo = -0.2', "an exponent's bounds lie in (0, 1)"),
        ('tau_peak_Nm = { max = 500.0 }', 'tau_peak_Nm = { limit = 500.0 }', "{max = limit, weight = w}"),
        ('[tune.validation]\nn = 3', '[tune.validation]\nn = 0', "tune.validation.n: got 0; must be > 0"),
    ],
)
def test_bad_tune_sections_are_rejected_before_compiling(tmp_path, old, new, message):
    assert old in SMALL
    with pytest.raises(ConfigError, match=re.escape(message)):
        tune_job.load(_write(tmp_path, SMALL.replace(old, new)))


def test_held_out_samples_are_fresh_draws(tmp_path):
    job = tune_job.load(_write(tmp_path, SMALL))
    assert job.held_out and job.train.size == 2 and job.validation.size == 3
    a = plan.setting_values(job.train, np.arange(2))["rel_H"]
    b = plan.setting_values(job.validation, np.arange(3))["rel_H"]
    assert not np.isin(a, b).any()


def test_tune_cli_writes_every_output_and_the_fragment_is_includable(tmp_path):
    path = _write(tmp_path, SMALL)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "tune", path, "--out", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    for f in ("tuned.toml", "loss.csv", "loss.png", "metrics.csv", "before_after.png", "report.md", "summary.json"):
        assert (out / f).stat().st_size > 0, f
    s = json.loads((out / "summary.json").read_text())
    assert s["simulations_gradient"] == s["simulations_random_search"] == 4 * 2 * 2
    assert s["winner"] in ("gradient", "random_search")
    cands = {(m["candidate"], m["samples"]) for m in s["metrics"]}
    assert cands == {(c, k) for c in ("start", "tuned", "tuned_odd", "random_search") for k in ("train", "validation")}
    loss = np.loadtxt(out / "loss.csv", delimiter=",", skiprows=1)
    assert loss.shape == (4, 3) and np.all(np.isfinite(loss))
    frag = (out / "tuned.toml").read_text()
    assert '"joint.sigma2" = "' in frag  # rounded to an odd/odd fraction
    user = _write(tmp_path, f'[sweep]\nname = "use"\nscenario = "joint"\ninclude = "{out / "tuned.toml"}"\n', "use.toml")
    sw = plan.load(user)
    np.testing.assert_allclose(sw.base.gains.joint.k1, s["tuned"]["joint.k1"], rtol=1e-12)
    num, den = s["odd_fractions"]["joint.sigma2"].split("/")
    np.testing.assert_allclose(sw.base.gains.joint.sigma2, int(num) / int(den), rtol=1e-12)


def test_bad_include_is_reported(tmp_path):
    frag = _write(tmp_path, '[params]\n"joint.k1" = 0.3\n[config]\ndt = 1e-3\n', "frag.toml")
    user = _write(tmp_path, f'[sweep]\nname = "use"\ninclude = "{frag}"\n', "use.toml")
    with pytest.raises(ConfigError, match=r"sweep.include: .*holds only \[params\]; found \[config\]"):
        plan.load(user)
    user = _write(tmp_path, '[sweep]\nname = "use"\ninclude = "missing.toml"\n', "use2.toml")
    with pytest.raises(ConfigError, match="sweep.include: got 'missing.toml'; cannot read"):
        plan.load(user)


@pytest.mark.slow
def test_shipped_joint_example_improves_true_settling_on_held_out_samples(tmp_path):
    job = tune_job.load(os.path.join(ROOT, "sweeps", "tune_joint.toml"))
    s = tune_job.run(job, str(tmp_path), progress=False)
    val = {m["candidate"]: m for m in s["metrics"] if m["samples"] == "validation"}
    assert val["tuned_odd"]["settled_fraction"] == 1.0
    assert val["tuned_odd"]["t_settle_max_s"] < 0.8 * val["start"]["t_settle_median_s"]
    assert val["tuned_odd"]["tau_peak_max_Nm"] < 1.1 * 150.0  # the soft constraint of the file
