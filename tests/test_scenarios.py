"""The scenarios' parameters: built on the host (no XLA program), and their initial states."""

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from smojax import scenario
from smojax.engine.scenarios import SCENARIOS, TASK_X0, initial_joint_angles, initial_positions
from smojax.physics.model import end_effector, inverse_kinematics
from smojax.physics.robots import paper_robots, stack_pair, unstack_pair
from smojax.studies import plan

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_building_parameters_compiles_no_program():
    """Every scenario, every controller's defaults and every shipped sweep's batches are built
    without compiling an XLA program (a fresh process: programs compiled by other tests would
    not be logged again here)."""
    code = textwrap.dedent("""
        import glob, logging, jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        import smojax
        from smojax.controllers import registered
        from smojax.studies import plan
        seen = []
        class Compiles(logging.Handler):
            def emit(self, record):
                if record.getMessage().startswith("Compiling "):
                    seen.append(record.getMessage()[:80])
        logging.getLogger("jax").addHandler(Compiles())
        with jax.log_compiles(True):
            for name in smojax.SCENARIOS:
                for ctrl in registered():
                    smojax.scenario(name, controller=getattr(ctrl, "name", ctrl))
            for f in sorted(glob.glob("sweeps/*.toml")):
                sw = plan.load(f)
                plan.build_batch(sw, np.arange(min(3, sw.size)))
        print("COMPILED", len(seen), seen)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "COMPILED 0 []" in r.stdout, r.stdout[-3000:]


@pytest.mark.parametrize("name", [n for n in SCENARIOS if n != "joint"])
def test_task_scenarios_start_at_their_printed_positions(name):
    p, _ = scenario(name)
    local, remote = unstack_pair(p.robot)
    for robot, q, x in zip((local, remote), p.init.q0, TASK_X0[name]):
        np.testing.assert_allclose(end_effector(robot, q), x, atol=1e-12)
        np.testing.assert_allclose(q[1], np.pi / 2, atol=1e-12)  # the bases put X(0) at maximal manipulability


def test_host_inverse_kinematics_matches_the_model():
    rng = np.random.default_rng(0)
    local, _ = paper_robots()
    q = np.stack([rng.uniform(-np.pi, np.pi, 200), rng.uniform(0.1, np.pi - 0.1, 200)], axis=-1)
    base = np.broadcast_to(np.asarray(local.base), (200, 2))
    l1, l2 = np.full(200, float(local.l1)), np.full(200, float(local.l2))
    x = initial_positions(l1, l2, base, q)
    x_model = np.asarray(jax.vmap(lambda qq: end_effector(local, qq))(q))
    np.testing.assert_allclose(x, x_model, rtol=0, atol=1e-14)
    back = initial_joint_angles(l1, l2, base, x, 1.0)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back - q))), 0.0, atol=1e-9)  # ill-conditioned near q2 = 0, pi
    q_model = np.asarray(jax.vmap(lambda xx: inverse_kinematics(local, xx, 1.0))(x))
    np.testing.assert_allclose(back, q_model, rtol=0, atol=1e-9)
    with np.errstate(all="raise"):  # outside the annulus: NaN, and no floating-point warning
        out = initial_joint_angles(l1[:1], l2[:1], base[:1], [[5.0, 5.0]], -1.0)
    assert np.isnan(out[0, 1])


def test_a_sweep_at_the_scenarios_positions_starts_from_the_scenarios_state(tmp_path):
    """The scenario's initial state and a sweep setting's at the same positions go through the
    same host-side inverse kinematics, on batches of any length: the same bits."""
    (xa, ya), (xb, yb) = TASK_X0["s2"]
    axes = "".join(f'[[axes]]\npath = "init.{leaf}"\nname = "{name}"\nvalues = {values!r}\n' for leaf, name, values in (
        ("x_a[0]", "xa", [0.7, xa, 0.9]), ("x_a[1]", "ya", [ya]), ("x_b[0]", "xb", [xb]), ("x_b[1]", "yb", [yb])))
    f = tmp_path / "x.toml"
    f.write_text(f'[sweep]\nscenario = "s2"\n[config]\nhorizon = 0.01\n{axes}')
    q0 = plan.build_batch(plan.load(str(f)), np.arange(3)).init.q0
    p, _ = scenario("s2")
    assert np.asarray(q0[1]).tobytes() == np.asarray(p.init.q0).tobytes()
    assert np.asarray(q0[0]).tobytes() != np.asarray(p.init.q0).tobytes()


def test_pairs_stacked_on_the_host_and_under_a_trace_agree():
    local, remote = paper_robots()
    host = stack_pair(local, remote)
    traced = jax.jit(stack_pair)(local, remote)
    for a, b in zip(jax.tree_util.tree_leaves(host), jax.tree_util.tree_leaves(traced)):
        assert a.dtype == b.dtype and np.asarray(a).tobytes() == np.asarray(b).tobytes()
    again = jax.jit(lambda r: unstack_pair(r)[1])(host)
    for a, b in zip(jax.tree_util.tree_leaves(unstack_pair(host)[1]), jax.tree_util.tree_leaves(again)):
        assert a.dtype == b.dtype and np.asarray(a).tobytes() == np.asarray(b).tobytes()
