"""Configurations x = (L, a, b) with u(s) = a + b s, their integrals and their validity.

A configuration travels through the library as a 5-vector ``[L, ax, ay, bx, by]`` (batches:
shape (N, 5)); :class:`Configuration` is the named form for user code.
"""

import dataclasses
import math

import numpy as np

from .validation import ConfigurationError, finite_array, finite_scalar


@dataclasses.dataclass(frozen=True)
class Configuration:
    """Exposed length ``length`` [m], curvature ``a`` [1/m] and gradient ``b`` [1/m^2]."""

    length: float
    a: tuple
    b: tuple

    @classmethod
    def from_vector(cls, x):
        """Build from ``[L, ax, ay, bx, by]``."""
        x = finite_array('configuration', x, (5,))
        return cls(float(x[0]), (float(x[1]), float(x[2])), (float(x[3]), float(x[4])))

    @classmethod
    def from_parts(cls, length, a, b):
        """Build from L, a (2,) and b (2,), refusing non-finite values and wrong lengths."""
        length = finite_scalar('length', length)
        a = finite_array('a', a, (2,))
        b = finite_array('b', b, (2,))
        return cls(length, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])))

    def as_vector(self):
        """Return ``[L, ax, ay, bx, by]`` as a float array of shape (5,)."""
        return np.array([self.length, *self.a, *self.b], dtype=float)


def as_config_vector(x):
    """Accept a Configuration or a 5-vector; return a validated float array of shape (5,)."""
    if isinstance(x, Configuration):
        return x.as_vector()
    return finite_array('configuration [L, ax, ay, bx, by]', x, (5,))


def as_config_batch(xs):
    """Validate a batch of configurations; return a float array of shape (N, 5)."""
    return finite_array('configurations [L, ax, ay, bx, by]', xs, (-1, 5))


def curvature_integrals(x):
    """Return U = int u ds and V = int s u ds over [0, L].

    Parameters
    ----------
    x : ndarray, shape (..., 5)
        Configurations.

    Returns
    -------
    U, V : ndarray, shape (..., 2)
        Tip angle vector [rad] and first moment [rad m].
    """
    length = x[..., 0:1]
    a, b = x[..., 1:3], x[..., 3:5]
    u_int = a * length + b * length ** 2 / 2
    v_int = a * length ** 2 / 2 + b * length ** 3 / 3
    return u_int, v_int


def configuration_from_integrals(length, u_int, v_int):
    """Invert :func:`curvature_integrals`: (L, U, V) to x = (L, a, b).

    The 2x2 system [[L, L^2/2], [L^2/2, L^3/3]] has determinant L^4 / 12 > 0 for L > 0.
    """
    length = np.asarray(length, dtype=float)
    a = (4 * u_int / length[..., None] - 6 * v_int / length[..., None] ** 2)
    b = (12 * v_int / length[..., None] ** 3 - 6 * u_int / length[..., None] ** 2)
    return np.concatenate([length[..., None], a, b], axis=-1)


def cross2(p, q):
    """2D cross product p_x q_y - p_y q_x over the last axis."""
    return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]


def fold_margin_coefficients(geometry, x):
    """Coefficients of w_j(s) = 1 + u(s) x d_j(s) = w0 + w1 s + w2 s^2 for each rack.

    Returns
    -------
    w0, w1, w2 : ndarray, shape (..., 6)
        The rack folds where w_j <= 0 (model.md section 4).
    """
    d0 = geometry.rack_offsets_at_guide(x[..., 0])
    e = geometry.rack_slopes()
    a = x[..., None, 1:3]
    b = x[..., None, 3:5]
    w0 = 1.0 + cross2(a, d0)
    w1 = cross2(a, e) + cross2(b, d0)
    w2 = cross2(b, e)
    return w0, w1, w2


def min_fold_margin(geometry, x):
    """Smallest w_j(s) over all racks and s in [0, L] (1 when straight; folding at 0)."""
    w0, w1, w2 = fold_margin_coefficients(geometry, x)
    length = x[..., 0:1]
    at_end = w0 + w1 * length + w2 * length ** 2
    # Interior extremum of the quadratic, where it lies inside (0, L).
    with np.errstate(divide='ignore', invalid='ignore'):
        s_star = np.where(w2 > 0, -w1 / (2 * w2), 0.0)
    s_star = np.clip(s_star, 0.0, length)
    at_star = w0 + w1 * s_star + w2 * s_star ** 2
    return np.minimum(np.minimum(w0, at_end), at_star).min(axis=-1)


def bend_ratio(geometry, x):
    """Largest rho |u(s)| over s in [0, L]; |a + b s| is convex, so its maximum is at an end."""
    length = x[..., 0:1]
    a, u_tip = x[..., 1:3], x[..., 1:3] + x[..., 3:5] * length
    peak = np.maximum(np.hypot(a[..., 0], a[..., 1]), np.hypot(u_tip[..., 0], u_tip[..., 1]))
    return geometry.rack_circumradius * peak


def check_configuration(geometry, x):
    """Refuse a configuration outside the arm's limits, with the specific reason.

    Checks, in order: L within [length_min, length_max]; rho |u(s)| <= bend_limit for every s;
    no rack folds (w_j(s) > 0 along every rack).

    Raises
    ------
    ConfigurationError
        Naming the violated limit, the value and the allowed range.
    """
    reason = configuration_problem(geometry, x)
    if reason:
        raise ConfigurationError(reason)


# Relative slack on the limits: a configuration exactly at a limit, computed in floating point,
# must count as inside it.
_LIMIT_SLACK = 1e-12


def _peak_bend_ratio(geometry, length, ax, ay, bx, by):
    """The largest rho |u(s)| over [0, L] (at an end: |a + b s| is convex); pure Python."""
    return geometry.rack_circumradius * max(math.hypot(ax, ay),
                                            math.hypot(ax + bx * length, ay + by * length))


def limit_clearance(geometry, x):
    """How far ``x`` (5,) lies inside the arm's limits: (length [m], bend ratio [1]).

    The distance of L from the nearer end of [length_min, length_max], and ``bend_limit``
    minus rho max |u(s)|; negative outside. Pure-Python arithmetic, like
    :func:`configuration_problem`; a caller with an approximate ``x`` decides with a margin.
    """
    length, ax, ay, bx, by = x.tolist() if hasattr(x, 'tolist') else x
    return (min(length - geometry.length_min, geometry.length_max - length),
            geometry.bend_limit - _peak_bend_ratio(geometry, length, ax, ay, bx, by))


def configuration_problem(geometry, x):
    """Return why ``x`` (shape (5,)) is invalid, or an empty string when it is valid.

    Pure-Python arithmetic: this runs on every call of every public function.
    """
    length, ax, ay, bx, by = x.tolist() if hasattr(x, 'tolist') else x
    if not geometry.length_min * (1 - _LIMIT_SLACK) <= length <= geometry.length_max * (
            1 + _LIMIT_SLACK):
        return ('exposed length L = %.9g m is outside [%g, %g] m'
                % (length, geometry.length_min, geometry.length_max))
    ratio = _peak_bend_ratio(geometry, length, ax, ay, bx, by)
    if ratio > geometry.bend_limit * (1 + _LIMIT_SLACK):
        return ('bend too strong: rho |u(s)| reaches %.6g, the limit is %g (|u| <= %.6g 1/m; '
                'a = [%.6g, %.6g] 1/m, b = [%.6g, %.6g] 1/m^2)'
                % (ratio, geometry.bend_limit, geometry.max_curvature, ax, ay, bx, by))
    # No rack folds: every rack hole lies within rho of the backbone (parallel racks at the
    # vertices, convergent racks on the sides of the triangle), so w = 1 + u x d >= 1 - rho |u|,
    # which the bend limit (< 1, enforced by ArmGeometry) keeps positive. min_fold_margin gives
    # the exact margin; the tests check this bound on random configurations.
    if ratio >= 1.0:
        return 'a rack folds: rho |u(s)| = %.6g >= 1 lets w = 1 + u x d reach 0' % ratio
    return ''


def valid_mask(geometry, xs):
    """Vectorised validity of configurations, shape (N, 5) -> bool (N,)."""
    length = xs[:, 0]
    ok = (length >= geometry.length_min * (1 - _LIMIT_SLACK)) & (
        length <= geometry.length_max * (1 + _LIMIT_SLACK))
    ok &= bend_ratio(geometry, xs) <= geometry.bend_limit * (1 + _LIMIT_SLACK)
    ok &= min_fold_margin(geometry, xs) > 0.0
    return ok


def uniform_configurations(geometry, rng, count):
    """Configurations spread uniformly over the arm's limits, shape (count, 5).

    L uniform in [length_min, length_max]; the curvatures at both ends, u(0) = a and
    u(L) = a + b L, each uniform over the disk |u| <= max_curvature (u is linear in s, so its
    largest magnitude is at an end: every sample is within the bend limit, with a margin of
    1e-9 of it for rounding).

    Parameters
    ----------
    geometry : ArmGeometry
    rng : numpy.random.Generator
    count : int

    Returns
    -------
    ndarray, shape (count, 5)
    """
    _check_count(count)
    length = rng.uniform(geometry.length_min, geometry.length_max, count)
    radius = geometry.max_curvature * (1 - 1e-9)
    base = _in_disk(rng, radius * np.sqrt(rng.random(count)))
    tip = _in_disk(rng, radius * np.sqrt(rng.random(count)))
    return np.column_stack([length, base, (tip - base) / length[:, None]])


def boundary_configurations(geometry, rng, count):
    """Configurations on the arm's limits, shape (count, 5).

    Each lies on at least one limit: L at an end of its range (each with probability 1/4,
    uniform otherwise) and one or both ends of the curvature on the bend limit (base, tip or
    both with probability 1/3 each; the other end uniform over the disk), 1e-9 of it inside.
    The corners where all three meet (a long arm bent as far as it goes at both ends, in
    different directions) are where solvers started from inside get stuck.
    """
    _check_count(count)
    length = rng.uniform(geometry.length_min, geometry.length_max, count)
    end = rng.random(count)
    length[end < 0.25] = geometry.length_min
    length[end > 0.75] = geometry.length_max
    radius = geometry.max_curvature * (1 - 1e-9)
    on_limit = rng.integers(0, 3, count)          # 0: base, 1: tip, 2: both
    inside = radius * np.sqrt(rng.random(count))
    base = _in_disk(rng, np.where(on_limit != 1, radius, inside))
    tip = _in_disk(rng, np.where(on_limit != 0, radius, inside))
    return np.column_stack([length, base, (tip - base) / length[:, None]])


def _check_count(count):
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError('count must be a positive integer, got %r' % (count,))


def _in_disk(rng, radii):
    """Points (N, 2) at the given radii (N,) in uniformly random directions."""
    angle = rng.uniform(0.0, 2 * np.pi, len(radii))
    return np.column_stack([radii * np.cos(angle), radii * np.sin(angle)])
