"""Vectorisable float64 ``sin``/``cos`` and ``log``, written in XLA's element-wise arithmetic.

On the CPU, XLA evaluates float64 ``sin``, ``cos`` and ``log`` one element at a time through
library calls, and a call keeps the rest of its kernel from being vectorised: measured on
one core (``python benchmarks/step_costs.py --part elementary``; docs/performance.md), a
16-term polynomial ran at 1.9 ns per element, ``log`` at 5.3 ns, both in one kernel at 9.3 ns.
The same functions written as a range reduction and a polynomial in additions,
multiplications and bit operations are vectorised with the rest of a kernel by XLA's fusion
emitters, to within 2 ulp of NumPy (tests/test_elementary.py):

* :func:`sincos`: Cody-Waite reduction by ``pi/2`` in three parts (exact products for
  ``|x| < 2^20 pi/2``, about 1.6e6 rad, far outside any angle of a setting that has not
  diverged), then the Taylor polynomials of sine
  (to ``r^17``) and cosine (to ``r^18``) on ``|r| <= pi/4``, whose truncation errors are below
  0.1 ulp. Outside the exact range the result is NaN rather than an inaccurate number.
* :func:`log`: ``x = m 2^e`` with ``m`` in ``[sqrt(1/2), sqrt(2))`` from the bits, then
  ``log m = 2 atanh(s)``, ``s = (m - 1)/(m + 1)``, ``|s| <= 0.172``, by its odd series to
  ``s^23``; ``log 2`` in two parts. Zero, negative, infinite and NaN inputs follow IEEE
  ``log``; subnormals count as zero, as everywhere in XLA's CPU arithmetic (which flushes them).

Which functions a trace uses is the *kind*: ``"xla"`` (``jnp.sin``, ``jnp.cos``, ``jnp.log``;
the default) or ``"vectorised"`` (the polynomials for float64, XLA's functions for float32,
which XLA vectorises already). :func:`functions` sets it for the code traced inside it; the
engine's code generation does so for the programs it compiles (:mod:`smojax.engine.codegen`:
the component form on a CPU). Derivatives are defined by ``custom_jvp`` (``d sin = cos dx``,
``d log = dx / x``), so gradients never pass through the bit manipulation.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from fractions import Fraction

import jax
import jax.numpy as jnp
from jax import lax

KINDS = ("xla", "vectorised")
_KIND = contextvars.ContextVar("smojax_elementary_kind", default="xla")
_HOLD = contextvars.ContextVar("smojax_elementary_hold", default=None)


@contextlib.contextmanager
def functions(kind: str):
    """Trace the code inside with the elementary functions of ``kind`` (one of :data:`KINDS`).

    Raises:
      ValueError: for an unknown ``kind``.
    """
    if kind not in KINDS:
        raise ValueError(f"elementary functions: got {kind!r}; allowed: {', '.join(KINDS)}")
    token = _KIND.set(kind)
    try:
        yield
    finally:
        _KIND.reset(token)


def active() -> str:
    """The kind in effect (:func:`functions`)."""
    return _KIND.get()


@contextlib.contextmanager
def held(hold):
    """Trace the code inside with each float64 polynomial :func:`log` evaluated as ``hold(fn)``,
    ``fn()`` being the logarithm (``None``: as it is). XLA's own functions (kind ``"xla"``,
    float32) are left as they are: in float32 holding them measured 0.97-0.98x.

    The component-form step passes a materialisation point (a conditional whose results are
    buffers), so that each logarithm is a kernel of its own instead of the head of its power's
    ``exp(a log x)`` kernel (:mod:`smojax.engine.components`).
    """
    token = _HOLD.set(hold)
    try:
        yield
    finally:
        _HOLD.reset(token)


# pi to 60 significant digits, for the splits below
_PI = Fraction("3.14159265358979323846264338327950288419716939937510582097494")


def _split(value: Fraction, bits: int) -> float:
    """``value`` rounded to ``bits`` significant bits (exactly representable in float64)."""
    e = math.floor(math.log2(abs(value)))
    scale = Fraction(2) ** (bits - 1 - e)
    return float(Fraction(round(value * scale)) / scale)


def _three_parts(value: Fraction, bits: int = 33) -> tuple[float, float, float]:
    hi = _split(value, bits)
    mid = _split(value - Fraction(hi), bits)
    return hi, mid, float(value - Fraction(hi) - Fraction(mid))


_PIO2 = _three_parts(_PI / 2)
_TWO_OVER_PI = float(2 / _PI)
_K_LIMIT = 2.0**20  # |k| below this: k times each 33-bit part of pi/2 is exact
# Taylor coefficients (-1)^k / (2k+1)!, k = 1..8, and (-1)^k / (2k)!, k = 1..9
_SIN = tuple(float(Fraction((-1) ** k, math.factorial(2 * k + 1))) for k in range(1, 9))
_COS = tuple(float(Fraction((-1) ** k, math.factorial(2 * k))) for k in range(1, 10))
# log 2 in two parts (the high one with 33 bits, so that e * hi is exact) and atanh's 2/(2k+1)
_LN2 = Fraction("0.693147180559945309417232121458176568075500134360255254120680")
_LN2_HI = _split(_LN2, 33)
_LN2_LO = float(_LN2 - Fraction(_LN2_HI))
_ATANH = tuple(float(Fraction(2, 2 * k + 1)) for k in range(1, 12))
_SQRT2 = math.sqrt(2.0)
_MANT = (1 << 52) - 1
_ONE_BITS = 1023 << 52


def _horner(z, coeffs):
    acc = jnp.asarray(coeffs[-1], z.dtype)
    for c in reversed(coeffs[:-1]):
        acc = acc * z + c
    return acc


def _sincos64(x):
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _PIO2[0]) - k * _PIO2[1]) - k * _PIO2[2]
    r = jnp.where(k == 0, x, r)  # keeps the sign of zero and the last bit of small x
    z = r * r
    s = r + (r * z) * _horner(z, _SIN)
    c = 1.0 + z * _horner(z, _COS)
    n = k - 4.0 * jnp.floor(k * 0.25)  # quadrant 0..3 (NaN for non-finite x)
    swap = (n == 1.0) | (n == 3.0)
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(n >= 2.0, -sin, sin)
    sin = jnp.where(x == 0, x, sin)  # sin(-0) = -0
    cos = jnp.where((n == 1.0) | (n == 2.0), -cos, cos)
    out = jnp.abs(k) >= _K_LIMIT  # outside the exact reduction: NaN, never a wrong number
    return jnp.where(out, jnp.nan, sin), jnp.where(out, jnp.nan, cos)


def _log64(x):
    bits = lax.bitcast_convert_type(x, jnp.int64)
    e = ((bits >> 52) & 0x7FF) - 1023
    m = lax.bitcast_convert_type((bits & _MANT) | _ONE_BITS, jnp.float64)  # [1, 2)
    big = m > _SQRT2
    m = jnp.where(big, 0.5 * m, m)
    ef = (e + jnp.where(big, 1, 0)).astype(jnp.float64)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    tail = s * z * _horner(z, _ATANH)  # 2 atanh(s) - 2 s
    y = ef * _LN2_HI + (ef * _LN2_LO + tail + 2.0 * s)
    y = jnp.where(x == 0, -jnp.inf, y)  # zero and, as XLA's CPU arithmetic flushes them, subnormals
    y = jnp.where(x < 0, jnp.nan, y)
    return jnp.where(jnp.isfinite(x), y, x + jnp.where(x < 0, jnp.nan, 0.0))


@jax.custom_jvp
def _sincos_d(x):
    return _sincos64(x)


@_sincos_d.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_d(x)
    return (s, c), (c * dx, -s * dx)


@jax.custom_jvp
def _log_d(x):
    return _log64(x)


@_log_d.defjvp
def _log_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return _log_d(x), dx / x


# Each under its own jit: a program that calls them many times traces and lowers each once
# per shape (the component step calls them a few dozen times; XLA inlines the calls).
_sincos_v = jax.jit(_sincos_d)
_log_v = jax.jit(_log_d)


def _library(x, kind: str | None) -> bool:
    """Whether ``x`` gets XLA's functions: kind ``"xla"`` (given, or in effect), or not float64."""
    return (kind or _KIND.get()) == "xla" or x.dtype != jnp.float64


def sincos(x, kind: str | None = None):
    """``(sin x, cos x)`` from one range reduction.

    Args:
      x: array of angles [rad], any shape.
      kind: ``"vectorised"`` (the polynomial for float64, XLA's functions for float32),
        ``"xla"`` (``jnp.sin``, ``jnp.cos``), or ``None``: the kind in effect (:func:`functions`).

    Returns:
      two arrays shaped and typed as ``x``.
    """
    x = jnp.asarray(x)
    if _library(x, kind):
        return jnp.sin(x), jnp.cos(x)
    return _sincos_v(x)


def log(x, kind: str | None = None):
    """Natural logarithm; ``kind`` as for :func:`sincos`. The float64 polynomial goes through the
    hold in effect (:func:`held`); XLA's functions do not."""
    x = jnp.asarray(x)
    if _library(x, kind):
        return jnp.log(x)
    hold = _HOLD.get()
    return _log_v(x) if hold is None else hold(lambda: _log_v(x))


def sin(x, kind: str | None = None):
    """Sine alone: XLA's ``sin`` where that is the kind; the polynomials evaluate both (the
    quadrant decides which one is the sine)."""
    x = jnp.asarray(x)
    return jnp.sin(x) if _library(x, kind) else _sincos_v(x)[0]
