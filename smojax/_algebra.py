"""A tiny algebra of 2-vectors and 2x2 matrices held as their scalar components.

The component-form step (:mod:`smojax.engine.components`) writes the paper's equations with
these two types, so that they still read ``H @ qdd + C @ qd`` while every operation is
element-wise on the components. Each component is an array of any shape (a scalar for one
setting, ``(B,)`` once the run is ``vmap``-ped), so XLA sees flat element-wise work over the
batch instead of ``(B, 2)`` and ``(B, 2, 2)`` arrays with 2-element minor axes, batched 2x2
``dot``s and ``stack`` concatenations.

Both types are NamedTuples (PyTrees): ``tree_map`` and ``jnp.where`` over them work leaf by
leaf. Arithmetic operators are overridden (``+`` adds, it does not concatenate tuples);
scalars (arrays broadcasting against the components) multiply and divide from either side.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Vec2(NamedTuple):
    """A 2-vector ``(x, y)``; the components are arrays of one shape."""

    x: object
    y: object

    def __add__(self, o):
        return Vec2(self.x + o.x, self.y + o.y)

    def __sub__(self, o):
        return Vec2(self.x - o.x, self.y - o.y)

    def __neg__(self):
        return Vec2(-self.x, -self.y)

    def __mul__(self, s):
        """Product with a scalar, or the element-wise product with another Vec2."""
        if isinstance(s, Vec2):
            return Vec2(self.x * s.x, self.y * s.y)
        return Vec2(self.x * s, self.y * s)

    __rmul__ = __mul__

    def __truediv__(self, s):
        if isinstance(s, Vec2):
            return Vec2(self.x / s.x, self.y / s.y)
        return Vec2(self.x / s, self.y / s)

    def dot(self, o):
        """``self . o``."""
        return self.x * o.x + self.y * o.y

    def map(self, f):
        """``Vec2(f(x), f(y))``."""
        return Vec2(f(self.x), f(self.y))

    def array(self, axis: int = -1):
        """The components stacked into one array along ``axis``."""
        return jnp.stack([self.x, self.y], axis=axis)


class Mat2(NamedTuple):
    """A 2x2 matrix ``[[a, b], [c, d]]``."""

    a: object
    b: object
    c: object
    d: object

    def __add__(self, o):
        return Mat2(self.a + o.a, self.b + o.b, self.c + o.c, self.d + o.d)

    def __sub__(self, o):
        return Mat2(self.a - o.a, self.b - o.b, self.c - o.c, self.d - o.d)

    def __neg__(self):
        return Mat2(-self.a, -self.b, -self.c, -self.d)

    def __mul__(self, s):
        """Product with a scalar."""
        return Mat2(self.a * s, self.b * s, self.c * s, self.d * s)

    __rmul__ = __mul__

    def __truediv__(self, s):
        return Mat2(self.a / s, self.b / s, self.c / s, self.d / s)

    def __matmul__(self, o):
        if isinstance(o, Vec2):
            return Vec2(self.a * o.x + self.b * o.y, self.c * o.x + self.d * o.y)
        return Mat2(
            self.a * o.a + self.b * o.c, self.a * o.b + self.b * o.d,
            self.c * o.a + self.d * o.c, self.c * o.b + self.d * o.d,
        )

    @property
    def T(self) -> "Mat2":
        return Mat2(self.a, self.c, self.b, self.d)

    def det(self):
        return self.a * self.d - self.b * self.c

    def inv(self) -> "Mat2":
        """The closed-form inverse (no check: a singular matrix gives inf/NaN)."""
        det = self.det()
        return Mat2(self.d / det, -self.b / det, -self.c / det, self.a / det)

    def solve(self, v: Vec2) -> Vec2:
        """``self^-1 v`` in closed form."""
        det = self.det()
        return Vec2((self.d * v.x - self.b * v.y) / det, (self.a * v.y - self.c * v.x) / det)

    def scale_columns(self, v: Vec2) -> "Mat2":
        """``self @ diag(v)``."""
        return Mat2(self.a * v.x, self.b * v.y, self.c * v.x, self.d * v.y)

    def array(self):
        """The ``(..., 2, 2)`` array."""
        return jnp.stack([jnp.stack([self.a, self.b], -1), jnp.stack([self.c, self.d], -1)], -2)


def vec(a) -> Vec2:
    """A Vec2 from an array whose last axis has 2 entries."""
    return Vec2(a[..., 0], a[..., 1])


def mat(a) -> Mat2:
    """A Mat2 from an array whose last two axes are 2x2."""
    return Mat2(a[..., 0, 0], a[..., 0, 1], a[..., 1, 0], a[..., 1, 1])


def identity_plus(s: Mat2) -> Mat2:
    """``I + s``."""
    return Mat2(1.0 + s.a, s.b, s.c, 1.0 + s.d)


def zeros_vec(like) -> Vec2:
    z = jnp.zeros_like(like)
    return Vec2(z, z)
