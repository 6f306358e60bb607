"""Validation at the library boundary: finite arrays of the right shape, specific errors."""

import numpy as np


class KinematicsError(ValueError):
    """Base class of every error the kinematics library raises for bad input."""


class GeometryError(KinematicsError):
    """An arm parameter is missing, unknown or outside its allowed range."""


class ConfigurationError(KinematicsError):
    """A configuration (or rack set) is outside the arm's limits; nothing was computed."""


def finite_array(name, value, shape=None):
    """Return ``value`` as a float array, refusing NaN, inf, wrong types and wrong shapes.

    Parameters
    ----------
    name : str
        What the value is, for the error message.
    value : array_like
        The input.
    shape : tuple of int or None, optional
        Required shape; ``-1`` matches any size in that place.

    Returns
    -------
    numpy.ndarray
        A float64 array (a copy when conversion was needed).

    Raises
    ------
    KinematicsError
        If ``value`` is not numeric, has the wrong shape or holds a non-finite number.
    """
    if isinstance(value, (str, bytes, dict)) or value is None:
        raise KinematicsError('%s must be numeric, got %s %r' % (name, type(value).__name__, value))
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise KinematicsError('%s must be numeric, got %r' % (name, value)) from None
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            s in (-1, n) for s, n in zip(shape, arr.shape, strict=True))
        if not ok:
            want = str(tuple('N' if s == -1 else s for s in shape)).replace("'", '')
            raise KinematicsError('%s must have shape %s, got shape %s' % (name, want, arr.shape))
    if not np.all(np.isfinite(arr)):
        shown = np.array2string(arr, threshold=12)
        raise KinematicsError('%s must be finite, got %s' % (name, shown))
    return arr


def finite_scalar(name, value):
    """Return ``value`` as a finite float; refuse booleans, strings, NaN and inf."""
    if isinstance(value, bool):
        raise KinematicsError('%s must be a number, got bool %r' % (name, value))
    return float(finite_array(name, value, ()))
