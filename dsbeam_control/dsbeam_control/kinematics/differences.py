"""Jacobians by finite differences: the library's one implementation.

Used where a model has no analytic derivative (the disk chain's racks and tip) and by the
statics' Newton steps. Central differences by default (error O(h^2)); forward differences
(n + 1 evaluations instead of 2 n) where a caller pays for every evaluation and has the value at
x already.
"""

import numpy as np


def relative_steps(x, step=1e-7):
    """Steps h_i = step * max(1, |x_i|): relative for large coordinates, absolute near zero."""
    return step * np.maximum(1.0, np.abs(np.asarray(x, dtype=float)))


def difference_jacobian(fn, x, steps, subtract=None, base=None):
    """Jacobian of ``fn`` at ``x`` (n,) by finite differences, shape (m, n).

    Parameters
    ----------
    fn : callable
        x (n,) -> value; values are compared by ``subtract``.
    steps : float or array_like, shape (n,)
        Step per coordinate (in the units of that coordinate).
    subtract : callable(a, b) -> ndarray (m,), optional
        The difference of two values as a vector (default ``a - b``); e.g. a rotation's
        logarithm for poses.
    base : value, optional
        fn(x): given, forward differences are taken from it; otherwise central differences.
    """
    x = np.asarray(x, dtype=float)
    steps = np.broadcast_to(np.asarray(steps, dtype=float), x.shape)
    subtract = subtract if subtract is not None else np.subtract
    cols = []
    for i, h in enumerate(steps):
        e = np.zeros_like(x)
        e[i] = h
        if base is None:
            cols.append(subtract(fn(x + e), fn(x - e)) / (2 * h))
        else:
            cols.append(subtract(fn(x + e), base) / h)
    return np.array(cols).T
