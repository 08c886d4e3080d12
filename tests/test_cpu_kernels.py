"""XLA's CPU kernels (``smojax.use_cpu_kernels``): the process-wide switch, its effect, the CLI option.

XLA reads its flags once per process, so each kind runs in subprocesses of its own (the suite
itself runs with XLA's defaults, ``"plain"``, the CLI's default).
"""

import json
import os
import platform
import subprocess
import sys
import warnings

import jax
import numpy as np
import pytest

import smojax
from smojax.engine import runtime
from smojax.studies.store import open_results

X86 = platform.machine().lower() in ("x86_64", "amd64")

# Three outputs that share a sine, and a product feeding a sum (a fused multiply-add where FMA
# instructions are allowed): XLA's default kernels write one output each and compute the sine
# in each of the three; with multi-output fusion it is computed once, in kernels with several
# outputs.
_KERNELS = """
import json, re, sys
import smojax
kind = smojax.use_cpu_kernels(sys.argv[1])
import os
import jax, jax.numpy as jnp

def f(x, y):
    s = jnp.sin(x) * 3.0 + 1.0
    return s * 2.0, s + 5.0, jnp.cos(s) * y + x

c = jax.jit(f).lower(jnp.ones(1000, jnp.float32), jnp.ones(1000, jnp.float32)).compile()
txt = c.as_text()
body = txt.split("ENTRY", 1)[1]
several = len(re.findall(r"= \\([^=]*\\) fusion\\(", body))  # kernels with a tuple of outputs
print(json.dumps([kind, several, len(re.findall(r" sine\\(", txt)), os.environ.get("XLA_FLAGS", "")]))
"""


def _env(**extra):
    """This process's environment without its ``XLA_FLAGS``, plus ``extra``."""
    return dict({k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}, **extra)


def _kernels(kind):
    r = subprocess.run([sys.executable, "-c", _KERNELS, kind], capture_output=True, text=True, timeout=120, env=_env())
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


# From jaxlib 0.12 the default loops ("split") set XLA's small-loop threshold (runtime.SPLIT_LOOP_BYTES).
_SPLIT = [f"{runtime.SMALL_LOOP_BYTES}={runtime.SPLIT_LOOP_BYTES}"] if runtime.jaxlib_version() >= (0, 12) else []


def test_each_kind_sets_its_flags_and_fused_kernels_compute_shared_values_once():
    plain, fma = _kernels("plain"), _kernels("fused-fma")
    # one output per kernel, the sine in each of three
    assert plain == ["plain", 0, 3, f"--xla_backend_extra_options={_SPLIT[0]}" if _SPLIT else ""]
    assert fma[0] == "fused-fma" and fma[1] >= 1 and fma[2] == 1  # several outputs, the sine once
    extra = f"--xla_backend_extra_options={','.join([runtime.MULTI_OUTPUT_FUSION] + _SPLIT)}"
    assert fma[3] == extra
    fused = _kernels("fused")
    if X86:
        assert fused[0] == "fused" and fused[1] >= 1 and fused[2] == 1
        assert fused[3] == f"{extra} --xla_cpu_max_isa=AVX"
    else:  # FMA cannot be switched off: the reproducible kernels are XLA's defaults
        assert fused == plain


def test_xla_flags_that_name_the_options_win(monkeypatch):
    flag = f"--xla_backend_extra_options={runtime.MULTI_OUTPUT_FUSION}"
    for flags, kind in ((f"--xla_force_host_platform_device_count=1 {flag}", "fused-fma"),
                        (f"{flag} --xla_cpu_max_isa=avx", "fused"),
                        ("--xla_backend_extra_options=-x86-asm-syntax=intel", "plain"),
                        ("--xla_cpu_max_isa=AVX2", "plain")):
        monkeypatch.setenv("XLA_FLAGS", flags)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the user's choice: no warning, nothing changed
            assert smojax.use_cpu_kernels("fused") == kind, flags
        assert os.environ["XLA_FLAGS"] == flags and runtime.cpu_kernels() == kind


def test_too_late_warns_and_changes_nothing(monkeypatch):
    jax.numpy.zeros(1).block_until_ready()  # JAX's backends start: XLA reads its flags now
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    with pytest.warns(UserWarning, match=r"before the first JAX computation"):
        assert smojax.use_cpu_kernels("fused-fma") == "plain"
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=1"
    assert smojax.use_cpu_kernels("plain") == "plain"  # nothing to set: no warning needed


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match=r"cpu kernels: got 'fast'; allowed: fused, fused-fma, plain"):
        smojax.use_cpu_kernels("fast")


def test_the_cli_refuses_an_unknown_kind(tmp_path):
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", "x.toml", "--out", str(tmp_path),
                        "--cpu-kernels", "fast"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--cpu-kernels: invalid choice: 'fast'" in r.stderr


_CONDITIONALS = """
import sys
import smojax
smojax.use_cpu_kernels(sys.argv[1])
import jax
jax.config.update("jax_enable_x64", True)
p, cfg = smojax.scenario("joint", horizon=0.01, engine="components")
txt = smojax.compile(cfg, batched=True).lower(smojax.broadcast_params(p, 2)).as_text()
print(txt.count("stablehlo.case") + txt.count("stablehlo.if"))
"""


@pytest.mark.parametrize("kind", ["plain", "fused-fma"])
def test_the_component_form_holds_its_stages_in_conditionals_only_without_fusion(kind):
    """The conditionals exist against XLA's duplication of work into several kernels, which
    multi-output fusion does not do: under a fused kind the stages are traced as they are."""
    r = subprocess.run([sys.executable, "-c", _CONDITIONALS, kind], capture_output=True, text=True, timeout=300,
                       env=_env())
    assert r.returncode == 0, r.stderr
    n = int(r.stdout.split()[-1])
    assert (n > 0) if kind == "plain" else (n == 0)


_SWEEP = """
[config]
horizon = 0.3
engine = "components"
[[axes]]
path = "task.k4c"
values = [0.5, 1.0, 2.0]
[[axes]]
path = "unc.rel_H"
random = { dist = "uniform", low = -0.3, high = 0.3, n = 2 }
"""
_KEEP = '[metrics]\nkeep = ["t_settle_s", "eps_d_mm"]\n'


def _sweep(tmp_path, name, *extra, file="s.toml"):
    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", str(tmp_path / file), "--out", str(out),
                        "--quiet", "--no-plot", "--no-compile-cache", *extra], capture_output=True, text=True,
                       timeout=600, env=_env())
    assert r.returncode == 0, r.stderr
    return open_results(str(out))


@pytest.fixture(scope="module")
def default_sweep(tmp_path_factory):
    """``_SWEEP`` with the CLI's defaults (plain kernels, split loops) on one device: the
    reference both the fused kernels and the whole loops are compared with."""
    tmp = tmp_path_factory.mktemp("default_kernels")
    (tmp / "s.toml").write_text(_SWEEP)
    return _sweep(tmp, "default", "--devices", "1")


def test_fused_kernels_keep_the_guarantees_and_differ_from_plain_in_rounding_only(tmp_path, default_sweep):
    """``--cpu-kernels fused``: a setting's bits do not depend on the device count, the chunk
    size or the metrics kept (the suite checks the same of the default kind); against the
    default, the same statuses and settling times, and the other metrics as close as the sliding
    modes leave rounding differences (here up to 7e-6 relative in the errors, and 1.3 % in the
    torque's total variation, a measure of the chattering itself); the store names the kind."""
    (tmp_path / "s.toml").write_text(_SWEEP)
    (tmp_path / "keep.toml").write_text(_SWEEP + _KEEP)
    fused = ("--cpu-kernels", "fused")
    one = _sweep(tmp_path, "one", *fused, "--devices", "1")
    three = _sweep(tmp_path, "three", *fused, "--devices", "3", "--chunk-size", "1")
    keep = _sweep(tmp_path, "keep", *fused, "--devices", "1", file="keep.toml")
    plain = default_sweep
    assert plain.attrs["cpu_kernels"] == "plain" and one.attrs["cpu_kernels"] == ("fused" if X86 else "plain")
    for k in one.data_vars:
        np.testing.assert_array_equal(one[k].values, three[k].values, err_msg=k)
    for k in ("t_settle_s", "eps_d_mm", "status"):
        np.testing.assert_array_equal(one[k].values, keep[k].values, err_msg=k)
    for k in ("status", "t_settle_s"):
        np.testing.assert_array_equal(one[k].values, plain[k].values, err_msg=k)
    for k in one.data_vars:
        rtol = 5e-2 if k.startswith("tv_") else 1e-4
        np.testing.assert_allclose(one[k].values, plain[k].values, rtol=rtol, atol=1e-12, err_msg=k)


# A time loop of 16 KiB: with loops="whole" XLA compiles it as one function (a call marked as small),
# without it the loop's body stays a sequence of kernels that its runtime dispatches.
_LOOPS = """
import json, sys
import smojax
kind = smojax.use_cpu_kernels(sys.argv[1], sys.argv[2])
import os
import jax, jax.numpy as jnp
from smojax.engine import runtime

def f(x):
    return jax.lax.scan(lambda c, _: (jnp.sin(c) * 0.5 + c, None), x, None, length=10)[0]

txt = jax.jit(f).lower(jnp.ones(4096, jnp.float32)).compile().as_text()  # above XLA's own 1 KiB
print(json.dumps([kind, runtime.cpu_loops(), "xla_cpu_small_call" in txt, os.environ.get("XLA_FLAGS", "")]))
"""


def _loops(kind, loops):
    r = subprocess.run([sys.executable, "-c", _LOOPS, kind, loops], capture_output=True, text=True, timeout=120,
                       env=_env())
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_whole_loops_compile_a_time_loop_as_one_function_and_combine_with_fusion():
    whole = f"{runtime.SMALL_LOOP_BYTES}={runtime.WHOLE_LOOP_BYTES}"
    # from jaxlib 0.12 XLA's own threshold compiles such a loop whole, and "split" sets it to 1 KiB
    assert _loops("plain", "split") == ["plain", "split", False, f"--xla_backend_extra_options={_SPLIT[0]}" if _SPLIT else ""]
    assert _loops("plain", "whole") == ["plain", "whole", True, f"--xla_backend_extra_options={whole}"]
    assert _loops("fused-fma", "whole") == [
        "fused-fma", "whole", True, f"--xla_backend_extra_options={runtime.MULTI_OUTPUT_FUSION},{whole}"]


def test_loops_named_by_xla_flags_are_read_and_left_alone(monkeypatch):
    for flags, kind, loops in (
            (f"--xla_backend_extra_options={runtime.SMALL_LOOP_BYTES}={runtime.WHOLE_LOOP_BYTES}", "plain", "whole"),
            (f"--xla_backend_extra_options={runtime.MULTI_OUTPUT_FUSION},{runtime.SMALL_LOOP_BYTES}=1024",
             "fused-fma", "split"),  # XLA's own threshold: only the tiniest loops
            (f"--xla_backend_extra_options={runtime.SMALL_LOOP_BYTES}=many", "plain", "split")):
        monkeypatch.setenv("XLA_FLAGS", flags)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert smojax.use_cpu_kernels("plain", "split") == kind, flags
        assert os.environ["XLA_FLAGS"] == flags and runtime.cpu_loops() == loops, flags


def test_unknown_loops_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"cpu loops: got 'one'; allowed: split, whole"):
        smojax.use_cpu_kernels("plain", "one")
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", "x.toml", "--out", str(tmp_path),
                        "--cpu-loops", "one"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--cpu-loops: invalid choice: 'one'" in r.stderr


def test_whole_loops_give_the_same_bits_as_split_ones(tmp_path, default_sweep):
    """``--cpu-loops whole`` changes how the loop is run, not its arithmetic: the component
    form's sweep gives XLA's default loops' results bit for bit, on one device and on three in
    chunks of one, and the store names the loops."""
    (tmp_path / "s.toml").write_text(_SWEEP)
    split = default_sweep
    whole = _sweep(tmp_path, "whole", "--cpu-loops", "whole", "--devices", "1")
    three = _sweep(tmp_path, "three", "--cpu-loops", "whole", "--devices", "3", "--chunk-size", "1")
    assert split.attrs["cpu_loops"] == "split" and whole.attrs["cpu_loops"] == "whole"
    for k in split.data_vars:
        np.testing.assert_array_equal(whole[k].values, split[k].values, err_msg=k)
        np.testing.assert_array_equal(three[k].values, split[k].values, err_msg=k)
