"""Configuration to rack lengths q(x) for the six racks, and their Jacobians dq/dx.

Rack j has body offset d_j(s) = d_j(0) + e_j s (e_j = 0 for parallel racks) and length

    l_j = int_0^L sqrt(w_j(s)^2 + |e_j|^2) ds,   w_j = 1 + u(s) x d_j(s)   (model.md section 4).

- parallel racks: exact closed form l = L + U x P (mean of the three is L exactly);
- convergent racks, ``exact``: n-point Gauss-Legendre (``nodes``), or adaptive QUADPACK to a
  tolerance (:func:`rack_lengths_adaptive`); ``first_order``: the closed form linear in (U, V).

The ``rack_lengths_*`` and ``rack_jacobian`` functions validate their configuration first and
refuse an invalid one. The kernels (``first_order_lengths``, ``exact_lengths``,
``first_order_jacobian``, ``exact_jacobian``) take finite float arrays and check no limit: the
model tiers and the estimator call them with configurations they have validated or that a solver
step produced.
"""

import dataclasses
import functools
import math

import numpy as np
from scipy import integrate

from .configuration import (
    as_config_batch,
    as_config_vector,
    check_configuration,
    cross2,
    curvature_integrals,
    valid_mask,
)
from .loads import StaticsError
from .validation import ConfigurationError, KinematicsError, finite_array

DEFAULT_NODES = 8


@functools.lru_cache(maxsize=64)
def gauss_legendre(nodes):
    """Gauss-Legendre nodes and weights on [0, 1] (read-only arrays of shape (nodes,))."""
    if not isinstance(nodes, (int, np.integer)) or isinstance(nodes, bool) or not 1 <= nodes <= 512:
        raise KinematicsError('Gauss-Legendre node count must be an integer in [1, 512], got %r'
                              % (nodes,))
    t, w = np.polynomial.legendre.leggauss(int(nodes))
    t, w = (t + 1) / 2, w / 2
    t.setflags(write=False)
    w.setflags(write=False)
    return t, w


def _parallel(geometry, x):
    u_int, _ = curvature_integrals(x)
    return x[..., 0:1] + u_int @ geometry.perp_parallel.T


def _cross_rows(perp, v):
    """Perp (..., 3, 2) @ v (..., 2) -> (..., 3): the 2D cross products v x d of three racks."""
    return (perp @ v[..., None])[..., 0]


def _perp_offsets_at_guide(geometry, length):
    """perp(d_ci(0)) of the convergent racks, (..., 3, 2), for exposed lengths (..., 1)."""
    return geometry.perp_proximal + (geometry.body_length - length)[..., None] * geometry.perp_slope


def first_order_lengths(geometry, x):
    """Rack lengths to first order in u, shape (..., 6) [m]: a kernel.

    A kernel takes a finite float array of configurations (..., 5) and checks no limit (the
    estimator's Gauss-Newton steps may pass outside them); the ``rack_lengths_*`` functions below
    validate first.
    """
    length = x[..., 0:1]
    u_int, v_int = curvature_integrals(x)
    c = geometry.convergent_stretch
    conv = length * c + (_cross_rows(_perp_offsets_at_guide(geometry, length), u_int)
                         + v_int @ geometry.perp_slope.T) / c
    return np.concatenate([_parallel(geometry, x), conv], axis=-1)


def _convergent_integrand(geometry, x, s_unit):
    """w(s) and sqrt(w^2 + |e|^2) of the convergent racks at s = L * s_unit, shape (3, n)."""
    w0, w1, w2 = (c[:, None] for c in _convergent_coefficients(geometry, x).T)
    s = x[0] * s_unit
    w = w0 + s * (w1 + s * w2)
    return w, np.sqrt(w * w + (geometry.convergent_stretch ** 2 - 1)[:, None])


def _convergent_coefficients(geometry, x):
    """w(s) = w0 + w1 s + w2 s^2 of the convergent racks: coefficients (..., 3, 3)."""
    length = x[..., 0:1]
    a, b = x[..., 1:3], x[..., 3:5]
    perp_d0 = _perp_offsets_at_guide(geometry, length)
    pa, pb = _cross_rows(perp_d0, a), _cross_rows(perp_d0, b)
    ea, eb = a @ geometry.perp_slope.T, b @ geometry.perp_slope.T
    return np.stack([1.0 + pa, ea + pb, eb], axis=-1)


@functools.lru_cache(maxsize=64)
def _quadratic_basis(nodes):
    t, _ = gauss_legendre(nodes)
    basis = np.stack([np.ones_like(t), t, t * t])
    basis.setflags(write=False)
    return basis


def exact_lengths(geometry, x, nodes=DEFAULT_NODES):
    """Rack lengths, convergent racks by ``nodes``-point Gauss-Legendre, (..., 6) [m]: a kernel.

    The one exact rack map (see :func:`first_order_lengths` for what a kernel is), in two
    arithmetics: one configuration (5,) is evaluated in floats by :class:`ExactRacksFloats`
    (several times faster than numpy for three racks), a batch (N, 5) by numpy below; the two
    agree to rounding (``test_stream``).
    """
    if x.ndim == 1:
        return _float_kernel(geometry, nodes)(x)
    length = x[..., 0:1]
    # w in the unit variable t = s / L: coefficients (1, L, L^2) times those in s.
    coeffs = _convergent_coefficients(geometry, x) * np.concatenate(
        [np.ones_like(length), length, length * length], axis=-1)[..., None, :]
    w = coeffs @ _quadratic_basis(nodes)                                  # (..., 3, nodes)
    e2 = (geometry.convergent_stretch ** 2 - 1)[:, None]
    conv = length * (np.sqrt(w * w + e2) @ gauss_legendre(nodes)[1])
    return np.concatenate([_parallel(geometry, x), conv], axis=-1)


class ExactRacksFloats:
    """:func:`exact_lengths` for one configuration in float arithmetic (a stream's hot path).

    The geometry's constants are unpacked once; an evaluation then costs a fraction of the
    numpy version's per-call overhead (same formula, equal to rounding).
    """

    def __init__(self, geometry, nodes=4):
        t, w = gauss_legendre(nodes)
        self._nodes = tuple(zip(t.tolist(), w.tolist(), strict=True))
        self._body = float(geometry.body_length)
        self._parallel = [tuple(row) for row in geometry.perp_parallel.tolist()]
        self._convergent = [
            (tuple(p), tuple(e), float(c * c - 1)) for p, e, c in zip(
                geometry.perp_proximal.tolist(), geometry.perp_slope.tolist(),
                geometry.convergent_stretch.tolist(), strict=True)]

    def __call__(self, x):
        """Rack lengths (6,) [m] of configuration ``x`` (5,)."""
        length, ax, ay, bx, by = x.tolist() if hasattr(x, 'tolist') else (float(v) for v in x)
        ux, uy = ax * length + bx * length * length / 2, ay * length + by * length * length / 2
        out = [length + px * ux + py * uy for px, py in self._parallel]
        free = self._body - length
        for (p0x, p0y), (ex, ey), e2 in self._convergent:
            dx, dy = p0x + free * ex, p0y + free * ey
            c0 = 1.0 + dx * ax + dy * ay
            c1 = length * (ex * ax + ey * ay + dx * bx + dy * by)
            c2 = length * length * (ex * bx + ey * by)
            total = 0.0
            for t, wt in self._nodes:
                w = c0 + t * (c1 + t * c2)
                total += wt * math.sqrt(w * w + e2)
            out.append(length * total)
        return np.array(out)


_GAUSS2_T, _GAUSS2_W = gauss_legendre(2)


def _offsets_along(geometry, length, s):
    """Rack hole offsets (x, y) at arc lengths ``s`` (any shape), each of shape s.shape + (6,)."""
    d = (geometry.rack_offsets_at_guide(length)
         + geometry.rack_slopes() * np.asarray(s)[..., None, None])
    return d[..., 0], d[..., 1]


def _folding_checked(w, what):
    if np.any(w <= 0):
        raise StaticsError('%s folds a rack (w = 1 + u x d reaches %.3g)' % (what, w.min()))
    return w


class ProfileRacks:
    """Rack lengths of a curvature profile linear between grid nodes (a loaded shape).

    The exact rack map for any profile u(s) given at grid nodes s: 2-point Gauss per step.
    A solve evaluates the racks several times on the same grid: the offsets and weights at the
    Gauss points are computed once here.
    """

    def __init__(self, geometry, s, length):
        self.s, self.length = s, length
        h = np.diff(s)
        self.sg = s[:-1, None] + h[:, None] * _GAUSS2_T                  # (S, 2)
        self.dx, self.dy = _offsets_along(geometry, length, self.sg)     # (S, 2, 6) each
        self.e2 = np.sum(geometry.rack_slopes() ** 2, axis=1)
        self.weights = h[:, None] * _GAUSS2_W[None, :]                   # (S, 2)

    def matches(self, s, length):
        """Whether this grid serves (s, length)."""
        return s is self.s and length == self.length

    def lengths(self, u, jacobian=False):
        """Rack lengths (6,) of profile u (G, 2); with ``jacobian`` also d/d(a, b) (6, 4)."""
        ug = u[:-1, None, :] + (u[1:] - u[:-1])[:, None, :] * _GAUSS2_T[None, :, None]
        w = _folding_checked(1 + ug[..., None, 0] * self.dy - ug[..., None, 1] * self.dx,
                             'the load is too large: the loaded shape')
        f = np.sqrt(w * w + self.e2)
        lengths = np.einsum('sgj,sg->j', f, self.weights)
        if not jacobian:
            return lengths
        ratio = w / f * self.weights[..., None]                          # (S, 2, 6)
        dx, dy, sg = self.dx, self.dy, self.sg
        jac = np.stack([np.einsum('sgj,sgj->j', ratio, dy), -np.einsum('sgj,sgj->j', ratio, dx),
                        np.einsum('sgj,sgj,sg->j', ratio, dy, sg),
                        -np.einsum('sgj,sgj,sg->j', ratio, dx, sg)], axis=1)
        return lengths, jac


def profile_nodes(length, nodes):
    """Arc lengths s_k = L t_k [m] and quadrature weights L w_k for ``nodes`` nodes on [0, L]."""
    t, w = gauss_legendre(nodes)
    return length * t, length * w


def rack_lengths_of_profile(geometry, length, u_nodes):
    """Exact rack lengths for a curvature profile given at the Gauss-Legendre nodes.

    Loads, contacts and the paper's Fourier deformations give profiles other than a + b s.

    Parameters
    ----------
    geometry : ArmGeometry
    length : float
        Exposed length L [m].
    u_nodes : array_like, shape (n, 2)
        u(s_k) at s_k = L t_k of :func:`profile_nodes`, body frame [1/m].

    Returns
    -------
    ndarray, shape (6,) [m]

    Raises
    ------
    KinematicsError
        A non-finite or wrongly shaped profile, or a rack that folds (w <= 0 at a node).
    """
    u = finite_array('curvature samples', u_nodes, (-1, 2))
    s, wl = profile_nodes(length, len(u))
    dx, dy = _offsets_along(geometry, length, s)                         # (n, 6) each
    w = _folding_checked(1 + u[:, None, 0] * dy - u[:, None, 1] * dx, 'the profile')
    return wl @ np.sqrt(w * w + np.sum(geometry.rack_slopes() ** 2, axis=1))


@functools.lru_cache(maxsize=32)
def _float_kernel(geometry, nodes):
    # Geometries are immutable and hash by their parameters: one kernel per arm and node count.
    return ExactRacksFloats(geometry, nodes)


def _check_batch(geometry, xs):
    ok = valid_mask(geometry, xs)
    if not np.all(ok):
        bad = int(np.flatnonzero(~ok)[0])
        try:
            check_configuration(geometry, xs[bad])
        except ConfigurationError as exc:
            raise ConfigurationError('configuration %d of the batch: %s' % (bad, exc)) from None


def rack_lengths_first_order(geometry, x):
    """Rack lengths q(x) to first order in u (closed form).

    Parameters
    ----------
    geometry : ArmGeometry
    x : Configuration or array_like, shape (5,)
        ``[L, ax, ay, bx, by]`` in m, 1/m, 1/m^2.

    Returns
    -------
    ndarray, shape (6,)
        Rack coordinates [m], order p0, p1, p2, c0, c1, c2.
    """
    x = as_config_vector(x)
    check_configuration(geometry, x)
    return first_order_lengths(geometry, x)


def rack_lengths_exact(geometry, x, nodes=DEFAULT_NODES):
    """Rack lengths q(x), exact integrals by ``nodes``-point Gauss-Legendre; shape (6,) [m]."""
    x = as_config_vector(x)
    check_configuration(geometry, x)
    return exact_lengths(geometry, x, nodes)


def adaptive_lengths(geometry, x, tol=1e-12):
    """Rack lengths with adaptive Gauss-Kronrod quadrature to absolute ``tol`` [m]: a kernel."""
    out = _parallel(geometry, x).tolist()
    length = x[0]
    for j in range(3):
        def integrand(s, j=j):
            return _convergent_integrand(geometry, x, np.array([s / length]))[1][j, 0]
        value, _ = integrate.quad(integrand, 0.0, length, epsabs=tol, epsrel=0.0, limit=200)
        out.append(value)
    return np.array(out)


def rack_lengths_adaptive(geometry, x, tol=1e-12):
    """Rack lengths q(x) with adaptive Gauss-Kronrod quadrature to absolute ``tol`` [m]."""
    x = as_config_vector(x)
    check_configuration(geometry, x)
    if not (isinstance(tol, (int, float)) and 1e-15 <= tol <= 1e-3):
        raise KinematicsError('tolerance must be in [1e-15, 1e-3] m, got %r' % (tol,))
    return adaptive_lengths(geometry, x, tol)


def rack_lengths_batch(geometry, xs, method='first_order', nodes=DEFAULT_NODES):
    """Vectorised rack lengths for N configurations.

    Parameters
    ----------
    xs : array_like, shape (N, 5)
    method : {'first_order', 'exact'}
    nodes : int
        Gauss-Legendre nodes for ``exact``.

    Returns
    -------
    ndarray, shape (N, 6) [m]

    Raises
    ------
    ConfigurationError
        Naming the first invalid configuration of the batch.
    """
    xs = as_config_batch(xs)
    _check_batch(geometry, xs)
    if method == 'first_order':
        return first_order_lengths(geometry, xs)
    if method == 'exact':
        return exact_lengths(geometry, xs, nodes)
    raise KinematicsError("method must be 'first_order' or 'exact', got %r" % (method,))


# ------------------------------------------------------------------------------------ Jacobians
def first_order_jacobian(geometry, x):
    """dq/dx of :func:`first_order_lengths` at one configuration (5,), (6, 5): a kernel."""
    length = x[0]
    a, b = x[1:3], x[3:5]
    u_tip = a + b * length
    u_int, _ = curvature_integrals(x)
    d0 = geometry.rack_offsets_at_guide(length)
    e = geometry.rack_slopes()
    c = np.sqrt(1 + np.sum(e ** 2, axis=-1))
    perp_d0 = np.stack([d0[:, 1], -d0[:, 0]], axis=1)   # d(U x d)/dU
    perp_e = np.stack([e[:, 1], -e[:, 0]], axis=1)
    jac = np.empty((6, 5))
    jac[:, 0] = c + (perp_d0 @ u_tip - cross2(u_int, e) + perp_e @ (length * u_tip)) / c
    jac[:, 1:3] = (length * perp_d0 + length ** 2 / 2 * perp_e) / c[:, None]
    jac[:, 3:5] = (length ** 2 / 2 * perp_d0 + length ** 3 / 3 * perp_e) / c[:, None]
    return jac


@functools.lru_cache(maxsize=64)
def _weighted_basis(nodes):
    """(w t^0, w t^1, w t^2) on the unit interval as rows, transposed: shape (nodes, 3)."""
    t, w = gauss_legendre(nodes)
    out = (_quadratic_basis(nodes) * w).T.copy()
    out.setflags(write=False)
    return out


def exact_jacobian(geometry, x, nodes=DEFAULT_NODES):
    """dq/dx of :func:`exact_lengths` at one configuration (5,), (6, 5): a kernel.

    Differentiated under the integral; d(0) moves with L at -e per metre.
    """
    length, ax, ay, bx, by = x.tolist()
    a, b = x[1:3], x[3:5]
    jac = np.empty((6, 5))
    perp_p = geometry.perp_parallel            # parallel racks: l = L + U x P
    jac[:3, 0] = 1 + perp_p @ (a + b * length)
    jac[:3, 1:3] = length * perp_p
    jac[:3, 3:5] = (0.5 * length * length) * perp_p
    perp_d0 = geometry.perp_proximal + (geometry.body_length - length) * geometry.perp_slope
    perp_e = geometry.perp_slope          # rows (e_y, -e_x)
    coeffs = np.stack([1.0 + perp_d0 @ a, length * (perp_e @ a + perp_d0 @ b),
                       (length * length) * (perp_e @ b)], axis=1)
    w = coeffs @ _quadratic_basis(nodes)
    e2 = (geometry.convergent_stretch ** 2 - 1)
    f = np.sqrt(w * w + e2[:, None])
    # Moments of w/f against t^0, t^1, t^2 with the Gauss weights; s = L t.
    r0, r1, r2 = ((w / f) @ _weighted_basis(nodes)).T
    r1, r2 = r1 * length, r2 * length * length
    d0y, d0x = perp_d0[:, 0], -perp_d0[:, 1]
    ey, ex = perp_e[:, 0], -perp_e[:, 1]
    w_end = coeffs.sum(axis=1)
    jac[3:, 0] = np.sqrt(w_end * w_end + e2) - length * ((ey * ax - ex * ay) * r0
                                                         + (ey * bx - ex * by) * r1)
    jac[3:, 1] = length * (r0 * d0y + r1 * ey)
    jac[3:, 2] = -length * (r0 * d0x + r1 * ex)
    jac[3:, 3] = length * (r1 * d0y + r2 * ey)
    jac[3:, 4] = -length * (r1 * d0x + r2 * ex)
    return jac


def rack_jacobian(geometry, x, method='exact', nodes=DEFAULT_NODES):
    """Analytic Jacobian dq/dx of the rack map, shape (6, 5) [m per unit of x]."""
    x = as_config_vector(x)
    check_configuration(geometry, x)
    if method == 'first_order':
        return first_order_jacobian(geometry, x)
    if method == 'exact':
        return exact_jacobian(geometry, x, nodes)
    raise KinematicsError("method must be 'first_order' or 'exact', got %r" % (method,))


# ------------------------------------------------------------------------------- rack maps
@dataclasses.dataclass(frozen=True)
class RackMap:
    """A rack map q(x) with its Jacobian dq/dx, both kernels (see :func:`first_order_lengths`).

    What a model tier uses for its racks and what the estimator inverts.

    Attributes
    ----------
    name : str
    lengths : callable(geometry, x (5,)) -> ndarray (6,) [m]
    jacobian : callable(geometry, x (5,)) -> ndarray (6, 5)
    """

    name: str
    lengths: object = dataclasses.field(repr=False)
    jacobian: object = dataclasses.field(repr=False)


@functools.lru_cache(maxsize=1)
def first_order_map():
    """The first-order closed-form rack map."""
    return RackMap('first_order', first_order_lengths, first_order_jacobian)


@functools.lru_cache(maxsize=64)
def exact_map(nodes=DEFAULT_NODES):
    """The exact rack map by ``nodes``-point Gauss-Legendre."""
    gauss_legendre(nodes)        # refuses a bad node count here, not at the first evaluation
    return RackMap('exact', functools.partial(exact_lengths, nodes=nodes),
                   functools.partial(exact_jacobian, nodes=nodes))


@functools.lru_cache(maxsize=64)
def adaptive_map(tol=1e-13, jacobian_nodes=64):
    """The exact rack map by adaptive quadrature to ``tol`` [m] (Jacobian: Gauss-Legendre)."""
    return RackMap('adaptive', functools.partial(adaptive_lengths, tol=tol),
                   functools.partial(exact_jacobian, nodes=jacobian_nodes))
