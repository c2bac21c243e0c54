"""Input checks shared by the controllers: shapes, finiteness, limit vectors.

Every check raises :class:`exo_hil.errors.ControlError` with a message that says
what was expected and what was found.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_hil.errors import ControlError

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)


def vector(value: ArrayLike, n: int, name: str) -> FloatArray:
    """Return ``value`` as a finite float vector of shape (n,), or raise.

    The fast path (an ndarray of the right shape and finite entries) costs one
    ``asarray`` and one dot product; the dot product is non-finite whenever an entry
    is NaN/inf (or so large that its square overflows, which is rejected too).
    """
    arr = value if type(value) is np.ndarray else np.asarray(value, dtype=np.float64)
    if arr.dtype is not _F64:
        arr = np.asarray(arr, dtype=np.float64)
    if arr.shape != (n,):
        raise ControlError(f"expected {name} of shape ({n},), got shape {arr.shape}")
    if not math.isfinite(arr.dot(arr)):
        bad = [i for i, v in enumerate(arr.tolist()) if not math.isfinite(v)]
        if bad:
            raise ControlError(f"expected finite {name}, got NaN/inf at index {bad}: {arr}")
        raise ControlError(f"expected {name} with |x| < 1e150, got {arr}")
    return arr


def per_joint(value: ArrayLike, n: int, name: str, *, allow_inf: bool = False) -> FloatArray:
    """Broadcast a scalar or a length-n sequence to a fresh vector of shape (n,)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ControlError(f"expected {name} as a scalar or shape ({n},), got shape {arr.shape}")
    if np.isnan(arr).any() or (not allow_inf and not np.isfinite(arr).all()):
        kind = "non-NaN" if allow_inf else "finite"
        raise ControlError(f"expected {kind} {name}, got {arr}")
    return np.array(arr, dtype=np.float64)


def square(value: ArrayLike | None, n: int, name: str, default: FloatArray) -> FloatArray:
    """Return a finite (n, n) float matrix (a copy), ``default`` when None."""
    if value is None:
        return np.array(default, dtype=np.float64)
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (n, n):
        raise ControlError(f"expected {name} of shape ({n}, {n}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ControlError(f"expected finite {name}, got {arr}")
    return arr


def positive(value: float, name: str, *, upper: float = math.inf, closed: bool = False) -> float:
    """Return ``value`` as float if ``0 < value`` (and ``value <= upper``), else raise."""
    v = float(value)
    ok = math.isfinite(v) and v > 0.0 and (v <= upper if closed else v < upper)
    if not ok:
        bound = f"<= {upper}" if closed else (f"< {upper}" if math.isfinite(upper) else "")
        raise ControlError(f"expected {name} > 0 {bound}".rstrip() + f", got {value!r}")
    return v


def check_n(n: int) -> int:
    """Return the joint count as int if it is a positive integer."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or int(n) < 1:
        raise ControlError(f"expected n as a positive integer, got {n!r}")
    return int(n)
