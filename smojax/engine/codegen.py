"""How XLA generates the code of the engine's programs (``SimConfig.codegen``).

A setting's results should not depend on how many other settings share its batch: a sweep
cuts its settings into chunks and the chunks over devices, and ``vmap`` over a batch should
equal a loop. On a CPU, XLA's default fusion emitters break that in the last bits: which
products and sums meet inside one generated kernel, and so which ``a * b + c`` become one
fused multiply-add, changes with the batch size (measured in docs/performance.md: one
setting's bits differed between batches of 1 and 3 settings in the reference form and between
every size tried in the component form; with FMA switched off for the whole process,
``--xla_cpu_max_isa=AVX``, the reference form's did not). The sliding modes then grow such
last bits to 1e-5..4e-3 relative in steady-state errors.

``codegen = "reproducible"`` (the default) makes a setting's bits independent of its batch,
in a way that depends on the step's form (``engine``):

* the default engine (pair arrays) is compiled with XLA's element-wise loop emitters (the
  per-program option ``xla_cpu_use_fusion_emitters = false``), which generate the same
  arithmetic for every element whatever the batch size, and compile in about 0.6x the time;
* the component form keeps XLA's fusion emitters, which vectorise its flat element-wise
  work (the loop emitters run long arithmetic chains at a quarter to a half of their speed),
  and its batched programs lay every batch out in rows of one fixed width, 64 places, which
  leave no loop a remainder (:mod:`smojax.engine.rows`): the code generated for a row is then
  the same for every batch size, place and device count. Its programs are traced with the vectorisable
  float64 ``sin``/``cos``/``log`` of :mod:`smojax._elementary`, which XLA's own library calls
  would keep from being vectorised (docs/performance.md, "Rows of one width").

``codegen = "xla"`` keeps XLA's defaults (one batch axis, XLA's functions) and makes no
bit-for-bit claim. Off the CPU, the programs are compiled with XLA's defaults. On a jaxlib
without the loop emitters (0.11 and later) the default engine is compiled with XLA's defaults
too, and its batched programs run their batches in chunks of one fixed size instead
(:func:`in_fixed_chunks`, :mod:`smojax.engine.chunks`): a setting's bits then do not depend
on the batch size, place or device count (the suite under 0.11.2 and 0.12.1). A run in time
segments still differs there from the same run in one call, so a sweep runs every chunk in
segments there (:mod:`smojax.studies.executor`). This fallback is silent: it is the supported
path on such a jaxlib, and :func:`loop_emitters` says which one a process has.

The options are per program (``jax.jit(..., compiler_options=...)``): nothing here changes
JAX's or XLA's process-wide configuration.
"""

from __future__ import annotations

import functools
import warnings
from typing import Callable

import jax

from smojax import _elementary

CODEGENS = ("reproducible", "xla")
ENGINES = ("reference", "components")
REPRODUCIBLE_CPU = {"xla_cpu_use_fusion_emitters": False}


@functools.lru_cache(maxsize=None)
def _cpu_accepts(options: tuple) -> bool:
    """Whether this jaxlib compiles a CPU program with ``options`` (tried once per process).

    An option this XLA does not know ("No such compile option", as jaxlib 0.11 and later say of
    the loop emitters') is refused silently: the chunks are the supported path there. Any other
    failure is refused with a warning that quotes it.
    """
    try:
        jax.jit(lambda x: x + 1.0).lower(0.0).compile(compiler_options=dict(options))
    except Exception as e:  # noqa: BLE001 - what XLA says is quoted, whatever its type
        if "No such compile option" not in str(e):
            warnings.warn(f"codegen: this jaxlib does not accept {dict(options)} ({str(e).splitlines()[0][:120]}); "
                          "compiling with XLA's defaults, and the default engine's batches in chunks of one size "
                          "(smojax.engine.chunks) so that a setting's bits do not depend on its batch",
                          stacklevel=3)
        return False
    return True


def _check(codegen: str, engine: str) -> None:
    if codegen not in CODEGENS:
        raise ValueError(f"codegen: got {codegen!r}; allowed: {', '.join(CODEGENS)}")
    if engine not in ENGINES:
        raise ValueError(f"codegen: got engine {engine!r}; allowed: {', '.join(ENGINES)}")


def in_fixed_rows(codegen: str, engine: str) -> bool:
    """Whether ``engine``'s batched programs under ``codegen`` lay their batches out in rows of
    one fixed width (:mod:`smojax.engine.rows`): the component form, reproducibly, on a CPU."""
    _check(codegen, engine)
    return codegen == "reproducible" and engine == "components" and jax.default_backend() == "cpu"


def loop_emitters() -> bool:
    """Whether this jaxlib compiles CPU programs with XLA's element-wise loop emitters (the
    per-program option of :data:`REPRODUCIBLE_CPU`; jaxlib 0.10 and earlier)."""
    return _cpu_accepts(tuple(sorted(REPRODUCIBLE_CPU.items())))


def in_fixed_chunks(codegen: str, engine: str) -> bool:
    """Whether ``engine``'s batched programs under ``codegen`` run their batches in chunks of
    one fixed size (:mod:`smojax.engine.chunks`): the default engine, reproducibly, on a CPU
    whose jaxlib has no loop emitters (:func:`loop_emitters`)."""
    _check(codegen, engine)
    return (codegen == "reproducible" and engine == "reference" and jax.default_backend() == "cpu"
            and not loop_emitters())


def elementary(codegen: str, engine: str = "reference") -> str:
    """The elementary functions ``engine``'s programs are traced with (:mod:`smojax._elementary`)."""
    return "vectorised" if in_fixed_rows(codegen, engine) else "xla"


def compiler_options(codegen: str, engine: str = "reference") -> dict | None:
    """The per-program XLA options for ``codegen`` and ``engine`` on the default backend
    (``None``: XLA's own).

    Raises:
      ValueError: for an unknown ``codegen`` or ``engine``.
    """
    _check(codegen, engine)
    if codegen == "xla" or jax.default_backend() != "cpu" or engine == "components":
        return None
    return dict(REPRODUCIBLE_CPU) if loop_emitters() else None


def jit(fn: Callable, codegen: str = "reproducible", engine: str = "reference", **kwargs) -> Callable:
    """``jax.jit(fn, **kwargs)`` compiled with the options of ``codegen`` for ``engine``'s
    programs, and traced with their elementary functions (:func:`elementary`).

    ``engine = "components"`` is for programs whose batches the caller lays out as
    :func:`in_fixed_rows` says; a component-form program on one batch axis (the tuner's)
    passes ``"reference"`` and gets the loop emitters.
    """
    opts = compiler_options(codegen, engine)
    kind = elementary(codegen, engine)
    if kind != "xla":
        inner = fn

        @functools.wraps(inner)
        def fn(*args, **kw):
            with _elementary.functions(kind):
                return inner(*args, **kw)

    if opts is None:
        return jax.jit(fn, **kwargs)
    try:
        return jax.jit(fn, compiler_options=opts, **kwargs)
    except TypeError:  # a JAX whose jit takes no compiler options
        warnings.warn("codegen: this JAX's jit takes no compiler_options; compiling with XLA's defaults",
                      stacklevel=2)
        return jax.jit(fn, **kwargs)
