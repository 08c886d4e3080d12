"""Channel and sensor impairments: exact nominal limit, transport delay, loss, noise, saturation."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from smojax import scenario, simulate
from smojax.physics.channel import quantise


def _imp(p, **kw):
    return p._replace(imp=p.imp._replace(**{k: jnp.asarray(v, float) for k, v in kw.items()}))


# The checks below share their compiled programs: S1 (or the joint scenario) for 0.3 s on the
# ideal link, the same with the link and the sensors on, and the link with every step saved.
H = 0.3
LINK = dict(channel=True, max_delay=0.06)


def _linked(name="s1", **kw):
    p, cfg = scenario(name, horizon=H, **kw)
    return p, dataclasses.replace(cfg, **LINK)


@pytest.mark.parametrize("name", ["s1", "joint"])
def test_zero_impairments_reproduce_the_nominal_run_bit_for_bit(name):
    p, cfg = scenario(name, horizon=H)
    nominal = simulate(p, cfg)
    impaired = simulate(p, dataclasses.replace(_linked(name)[1], sensors=True))
    for k in nominal.metrics._fields:
        np.testing.assert_array_equal(np.asarray(getattr(impaired.metrics, k)), np.asarray(getattr(nominal.metrics, k)), err_msg=k)
    np.testing.assert_array_equal(np.asarray(impaired.final.q), np.asarray(nominal.final.q))


def test_a_transport_delay_shifts_the_received_signal_by_exactly_d():
    p, cfg = _linked(save_every=1)
    d = (0.05, 0.02)  # local -> remote, remote -> local [s]
    p = _imp(p, delay=d)
    delayed = simulate(p, cfg)
    tr = delayed.traj
    sent, used = tr.diag.link.sent, tr.diag.link.used
    for j, dj in enumerate(d):
        k = int(round(dj / cfg.dt))
        for field in ("q", "qd", "x", "xhat_dot"):
            s, u = np.asarray(getattr(sent, field))[:, j], np.asarray(getattr(used, field))[:, j]
            np.testing.assert_array_equal(u[k:], s[:-k])  # received(t) == sent(t - d), exactly
            np.testing.assert_array_equal(u[:k], np.broadcast_to(s[0], u[:k].shape))  # holds X(0) until arrival
    # and the delay changes the closed loop (the error settles later than on the ideal link)
    ideal = simulate(*scenario("s1", horizon=H))
    assert float(delayed.metrics.iae_task_mm_s) != float(ideal.metrics.iae_task_mm_s)


def test_time_varying_delay_stays_within_its_bound_and_is_causal():
    p, cfg = _linked(save_every=1)
    p = _imp(p, delay=(0.02, 0.02), jitter_amp=(0.01, 0.01), jitter_freq=(5.0, 5.0))
    tr = simulate(p, cfg).traj
    s, u = np.asarray(tr.diag.link.sent.q)[:, 0, 0], np.asarray(tr.diag.link.used.q)[:, 0, 0]
    t = np.asarray(tr.t)
    for n in range(40, len(t)):
        k = int(np.round((0.02 + 0.01 * np.sin(2 * np.pi * 5.0 * t[n])) / cfg.dt))
        assert 10 <= k <= 30
        assert u[n] == s[n - k]


def test_packet_loss_holds_the_last_value_and_is_seeded():
    p, cfg = _linked(save_every=1)
    lossy = _imp(p, loss=(0.5, 0.0), seed=3.0)
    tr = simulate(lossy, cfg).traj
    s, u = np.asarray(tr.diag.link.sent.q)[:, 0, 0], np.asarray(tr.diag.link.used.q)[:, 0, 0]
    fresh = u == s
    held = ~fresh
    assert 0.35 < held.mean() < 0.65
    idx = np.flatnonzero(held)
    idx = idx[idx > 0]
    np.testing.assert_array_equal(u[idx], u[idx - 1])  # zero-order hold of the last used packet
    np.testing.assert_array_equal(np.asarray(tr.diag.link.used.q)[:, 1], np.asarray(tr.diag.link.sent.q)[:, 1])  # no loss
    again = simulate(lossy, cfg).traj
    np.testing.assert_array_equal(np.asarray(again.diag.link.used.q), np.asarray(tr.diag.link.used.q))
    other = simulate(_imp(p, loss=(0.5, 0.0), seed=4.0), cfg).traj
    assert not np.array_equal(np.asarray(other.diag.link.used.q), np.asarray(tr.diag.link.used.q))


def test_quantisation_and_saturation():
    np.testing.assert_allclose(np.asarray(quantise(jnp.asarray([0.26, -0.74, 1.0]), jnp.asarray(0.5))), [0.5, -0.5, 1.0])
    np.testing.assert_array_equal(np.asarray(quantise(jnp.asarray([0.26]), jnp.asarray(0.0))), [0.26])
    p, cfg = _linked(save_every=1)  # on the link without delays, which is the ideal link (above)
    tr = simulate(_imp(p, tau_max=5.0), cfg).traj
    tau = np.asarray(tr.diag.tau)
    assert np.max(np.abs(tau)) <= 5.0 and np.isclose(np.max(np.abs(tau)), 5.0)


def test_sensor_noise_reaches_the_controller_only_when_on():
    p, cfg = scenario("s1", horizon=H)
    noisy = _imp(p, noise_q=1e-3, noise_qd=1e-2, seed=1.0)
    on = simulate(noisy, dataclasses.replace(_linked()[1], sensors=True))  # the link without delays
    off = simulate(noisy, cfg)
    base = simulate(p, cfg)
    assert float(off.metrics.tv_tau_Nm) == float(base.metrics.tv_tau_Nm)
    assert float(on.metrics.tv_tau_Nm) > float(base.metrics.tv_tau_Nm)
    assert int(on.status) == 0


def test_plant_parameter_errors_perturb_the_plant_only():
    from smojax.engine.step import plant_robot

    p, cfg = scenario("s1", horizon=H)
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(plant_robot(p), p.robot))
    q = p._replace(unc=p.unc._replace(rel_m=jnp.asarray([[0.2, -0.1], [0.0, 0.3]]), rel_I=jnp.full((2, 2), 0.1),
                                      rel_lc2=jnp.asarray([0.05, 0.0])))
    r = plant_robot(q)
    np.testing.assert_allclose(np.asarray(r.m1), np.asarray(p.robot.m1) * [1.2, 1.0])
    np.testing.assert_allclose(np.asarray(r.m2), np.asarray(p.robot.m2) * [0.9, 1.3])
    np.testing.assert_allclose(np.asarray(r.l3), np.asarray(p.robot.l3) * [1.05, 1.0])
    base, pert = simulate(p, cfg), simulate(q, cfg)
    assert int(pert.status) == 0
    assert float(pert.metrics.eps_d_mm) != float(base.metrics.eps_d_mm)  # the plant, not the model, changed
    assert float(pert.metrics.tau_peak_Nm) != float(base.metrics.tau_peak_Nm)


@pytest.mark.parametrize("name", ["s1", "joint"])
def test_compiling_out_unused_plant_errors_and_saturation_is_exact(name):
    p, cfg = scenario(name, horizon=H)
    full = simulate(p, cfg)
    lean = simulate(p, dataclasses.replace(cfg, plant_errors=False, saturation=False))
    for k in full.metrics._fields:
        np.testing.assert_array_equal(np.asarray(getattr(lean.metrics, k)), np.asarray(getattr(full.metrics, k)), err_msg=k)


def test_sweep_loader_compiles_out_only_what_the_file_never_sets(tmp_path):
    from smojax.studies import plan

    base = '[sweep]\nname = "x"\nscenario = "s1"\n'
    f = tmp_path / "a.toml"
    f.write_text(base)
    cfg = plan.load(str(f)).config
    assert not cfg.plant_errors and not cfg.saturation and not cfg.channel and not cfg.sensors
    f.write_text(base + '[params]\n"imp.tau_max" = 30.0\n[[axes]]\npath = "unc.rel_m[0,1]"\nvalues = [0.0, 0.1]\n')
    cfg = plan.load(str(f)).config
    assert cfg.plant_errors and cfg.saturation
