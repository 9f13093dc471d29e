"""2-D vector helpers: the one home of dot, cross (``det``), perp, pair and normalize.

Two representations, each kept where it is the cheaper one:

* real arrays of shape (..., 2), [x, y] on the last axis: the half-planes, the LP and the filter
  of ``rvop_dist.safety``, and the ORCA baseline (``rvop_dist.eval.orca``);
* complex arrays x + iy (``cdot``, ``ccross``): the RVOp geometry (``rvop_dist.obs.rvop``,
  ``rvop_dist.obs.contours``), where a rotation is one complex product and a translation one sum.
  Viewing those as (..., 2) real arrays would cost a copy for every non-contiguous slice, so the
  complex pair is a second representation of the same products, not a duplicate: ``ccross(a, b)``
  is ``det`` of the (x, y) pairs, term by term, with the same rounding.

The complex dot and cross are formed from real and imaginary parts, not from complex products
(``conj(a) * b``): numpy may fuse those (FMA), and then ``ccross(v, v)`` is not exactly 0, which
breaks the RVOp rule "theta = 0 for v_n itself".

The loop reference ``rvop_dist.obs.reference`` keeps its own plain-float helpers on purpose: the
tests compare the vectorised geometry against it, so it shares no code with it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
ComplexArray = npt.NDArray[np.complex128]

_PERP = np.array([-1.0, 1.0])  # (x, y) -> (-y, x) as a swap and a sign: cheaper than np.stack


def det(a: FloatArray, b: FloatArray) -> FloatArray:
    """2-D cross product a_x b_y - a_y b_x of (..., 2) arrays: > 0 when b is left of a."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def perp(a: FloatArray) -> FloatArray:
    """Rotate by +90 degrees."""
    return a[..., ::-1] * _PERP


def pair(x: FloatArray, y: FloatArray) -> FloatArray:
    """(..., 2) from x and y (np.stack costs several times more on the small arrays used here)."""
    out = np.empty(np.broadcast_shapes(np.shape(x), np.shape(y)) + (2,))
    out[..., 0], out[..., 1] = x, y
    return out


def normalize(a: FloatArray) -> FloatArray:
    """Unit vectors along the rows of ``a``; a zero row stays zero."""
    n = np.sqrt(dot(a, a))[..., None]
    return a / np.where(n > 0.0, n, 1.0)


def cdot(a: ComplexArray, b: ComplexArray) -> FloatArray:
    """``dot`` of complex points x + iy."""
    return a.real * b.real + a.imag * b.imag


def ccross(a: ComplexArray, b: ComplexArray) -> FloatArray:
    """``det`` of complex points x + iy."""
    return a.real * b.imag - a.imag * b.real
