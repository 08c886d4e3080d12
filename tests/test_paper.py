"""Section 4 reproduced with the defaults (the claims checked here are listed in docs/paper-notes.md)."""

import numpy as np
import pytest

from smojax import STATUS_OK, scenario, simulate


@pytest.fixture(scope="module")
def joint_run():
    p, cfg = scenario("joint")
    return simulate(p, cfg)


def test_joint_space_errors_below_1e3_rad_within_15s(joint_run):
    m = joint_run.metrics
    assert int(joint_run.status) == STATUS_OK
    assert float(m.t_settle_joint_s) < 15.0
    assert float(m.e_final_rad) < 1e-4


def test_joint_space_observer_error_below_0p1_Nm_after_1s(joint_run):
    assert float(joint_run.metrics.obs_err_max_Nm) < 0.1


@pytest.mark.parametrize("name", ["s1", "s2"])
def test_scenarios_settle_to_1mm_within_5s(name):
    p, cfg = scenario(name)
    r = simulate(p, cfg)
    assert int(r.status) == STATUS_OK
    assert float(r.metrics.t_settle_task_s) < 5.0
    assert float(r.metrics.eps_ss_mm) < 0.05


def _displacement(force_feedback):
    p, cfg = scenario("task", force_feedback=force_feedback, save_every=100, horizon=15.0)
    r = simulate(p, cfg)
    t, X, eps = np.asarray(r.traj.t), np.asarray(r.traj.diag.x), np.asarray(r.traj.diag.eps)
    i5, i10, i14 = (int(np.argmin(abs(t - v))) for v in (5.0, 10.0, 14.0))
    return r, np.linalg.norm(X[i10, 0] - X[i5, 0]), np.linalg.norm(eps[i14, 0])


def test_task_space_local_robot_follows_the_operator_with_force_feedback():
    r, disp, eps_after = _displacement(True)
    assert int(r.status) == STATUS_OK
    assert disp > 0.03  # the operator moves the local arm by centimetres
    assert eps_after < 1e-3  # and the remote has caught up (below 1 mm) 4 s after release


def test_without_force_feedback_the_observer_cancels_the_operator():
    _, disp, _ = _displacement(False)
    assert disp < 1e-4
