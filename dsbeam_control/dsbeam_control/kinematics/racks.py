"""Configuration to rack lengths q(x) for the six racks, and their Jacobians dq/dx.

Rack j has body offset d_j(s) = d_j(0) + e_j s (e_j = 0 for parallel racks) and length

    l_j = int_0^L sqrt(w_j(s)^2 + |e_j|^2) ds,   w_j = 1 + u(s) x d_j(s)   (model.md section 4).

- parallel racks: exact closed form l = L + U x P (mean of the three is L exactly);
- convergent racks, ``exact``: n-point Gauss-Legendre (``nodes``), or adaptive QUADPACK to a
  tolerance (:func:`rack_lengths_adaptive`); ``first_order``: the closed form linear in (U, V).

Every public function validates its configuration first and refuses an invalid one.
Kernels prefixed ``_`` take already-validated arrays of shape (..., 5).
"""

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
from .validation import ConfigurationError, KinematicsError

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
    return x[..., 0:1] + cross2(u_int[..., None, :], geometry.parallel_offsets)


def _integrals_single(x):
    length, ax, ay, bx, by = x.tolist()
    l2, l3 = length * length, length ** 3
    u_int = np.array([ax * length + bx * l2 / 2, ay * length + by * l2 / 2])
    v_int = np.array([ax * l2 / 2 + bx * l3 / 3, ay * l2 / 2 + by * l3 / 3])
    return length, u_int, v_int


def _first_order(geometry, x):
    """Rack lengths to first order in u, shape (..., 6)."""
    if x.ndim == 1:
        length, u_int, v_int = _integrals_single(x)
        perp_d0 = geometry._perp_proximal + (geometry.body_length - length) * geometry._perp_slope
        c = geometry._convergent_stretch
        conv = length * c + (perp_d0 @ u_int + geometry._perp_slope @ v_int) / c
        return np.concatenate([length + geometry._perp_parallel @ u_int, conv])
    u_int, v_int = curvature_integrals(x)
    d0 = geometry.convergent_offsets_at_guide(x[..., 0])
    e = geometry.convergent_slopes
    c = geometry._convergent_stretch
    conv = (x[..., 0:1] * c
            + (cross2(u_int[..., None, :], d0) + cross2(v_int[..., None, :], e)) / c)
    return np.concatenate([_parallel(geometry, x), conv], axis=-1)


def _convergent_coefficients(geometry, x):
    """w(s) = w0 + w1 s + w2 s^2 of the three convergent racks, each of shape (..., 3)."""
    d0 = geometry.convergent_offsets_at_guide(x[..., 0])
    e = geometry.convergent_slopes
    a = x[..., None, 1:3]
    b = x[..., None, 3:5]
    return 1.0 + cross2(a, d0), cross2(a, e) + cross2(b, d0), cross2(b, e)


def _convergent_integrand(geometry, x, s_unit):
    """w(s) and sqrt(w^2 + |e|^2) of the convergent racks at s = L * s_unit, shape (..., 3, n)."""
    w0, w1, w2 = (c[..., None] for c in _convergent_coefficients(geometry, x))
    s = x[..., 0, None, None] * s_unit
    w = w0 + s * (w1 + s * w2)
    e2 = (geometry._convergent_stretch ** 2 - 1)[:, None]
    return w, np.sqrt(w * w + e2), s


@functools.lru_cache(maxsize=64)
def _quadratic_basis(nodes):
    t, _ = gauss_legendre(nodes)
    basis = np.stack([np.ones_like(t), t, t * t])
    basis.setflags(write=False)
    return basis


def _exact(geometry, x, nodes=DEFAULT_NODES):
    """Rack lengths by n-point Gauss-Legendre on the convergent racks, shape (..., 6)."""
    t, wts = gauss_legendre(nodes)
    if x.ndim == 1:
        length, u_int, _ = _integrals_single(x)
        a, b = x[1:3], x[3:5]
        perp_d0 = geometry._perp_proximal + (geometry.body_length - length) * geometry._perp_slope
        perp_e = geometry._perp_slope
        coeffs = np.stack([1.0 + perp_d0 @ a, length * (perp_e @ a + perp_d0 @ b),
                           (length * length) * (perp_e @ b)], axis=1)
        w = coeffs @ _quadratic_basis(nodes)
        e2 = (geometry._convergent_stretch ** 2 - 1)[:, None]
        conv = length * (np.sqrt(w * w + e2) @ wts)
        return np.concatenate([length + geometry._perp_parallel @ u_int, conv])
    _, f, _ = _convergent_integrand(geometry, x, t)
    conv = x[..., 0:1] * (f @ wts)
    return np.concatenate([_parallel(geometry, x), conv], axis=-1)


class ExactRacksFloats:
    """:func:`_exact` for one configuration in float arithmetic (a stream's hot path).

    The geometry's constants are unpacked once; an evaluation then costs a fraction of the
    numpy version's per-call overhead (same formula, equal to rounding).
    """

    def __init__(self, geometry, nodes=4):
        t, w = gauss_legendre(nodes)
        self._nodes = tuple(zip(t.tolist(), w.tolist(), strict=True))
        self._body = float(geometry.body_length)
        self._parallel = [tuple(row) for row in geometry._perp_parallel.tolist()]
        self._convergent = [
            (tuple(p), tuple(e), float(c * c - 1)) for p, e, c in zip(
                geometry._perp_proximal.tolist(), geometry._perp_slope.tolist(),
                geometry._convergent_stretch.tolist(), strict=True)]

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
    return _first_order(geometry, x)


def rack_lengths_exact(geometry, x, nodes=DEFAULT_NODES):
    """Rack lengths q(x), exact integrals by ``nodes``-point Gauss-Legendre; shape (6,) [m]."""
    x = as_config_vector(x)
    check_configuration(geometry, x)
    return _exact(geometry, x, nodes)


def rack_lengths_adaptive(geometry, x, tol=1e-12):
    """Rack lengths q(x) with adaptive Gauss-Kronrod quadrature to absolute ``tol`` [m]."""
    x = as_config_vector(x)
    check_configuration(geometry, x)
    if not (isinstance(tol, (int, float)) and 1e-15 <= tol <= 1e-3):
        raise KinematicsError('tolerance must be in [1e-15, 1e-3] m, got %r' % (tol,))
    out = _parallel(geometry, x).tolist()
    length = x[0]
    for j in range(3):
        def integrand(s, j=j):
            return _convergent_integrand(geometry, x, np.array([s / length]))[1][j, 0]
        value, _ = integrate.quad(integrand, 0.0, length, epsabs=tol, epsrel=0.0, limit=200)
        out.append(value)
    return np.array(out)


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
        return _first_order(geometry, xs)
    if method == 'exact':
        return _exact(geometry, xs, nodes)
    raise KinematicsError("method must be 'first_order' or 'exact', got %r" % (method,))


# ------------------------------------------------------------------------------------ Jacobians
def _jacobian_first_order(geometry, x):
    length = x[0]
    a, b = x[1:3], x[3:5]
    u_tip = a + b * length
    u_int, v_int = curvature_integrals(x)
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


def _jacobian_exact(geometry, x, nodes=DEFAULT_NODES):
    if x.ndim == 1:
        return _jacobian_exact_single(geometry, x, nodes)
    length = x[0]
    a, b = x[1:3], x[3:5]
    jac = np.empty((6, 5))
    # Parallel racks: l = L + U x P.
    perp_p = np.stack([geometry.parallel_offsets[:, 1], -geometry.parallel_offsets[:, 0]], axis=1)
    jac[:3, 0] = 1 + perp_p @ (a + b * length)
    jac[:3, 1:3] = length * perp_p
    jac[:3, 3:5] = length ** 2 / 2 * perp_p
    # Convergent racks: differentiate under the integral; d(0) moves with L at -e per metre.
    t, wts = gauss_legendre(nodes)
    w, f, s = _convergent_integrand(geometry, x, t)
    ratio = w / f                                          # (3, n)
    e = geometry.convergent_slopes                         # (3, 2)
    d0 = geometry.convergent_offsets_at_guide(length)
    d = d0[:, None, :] + e[:, None, :] * s[..., None]      # (3, n, 2)
    u = a + b * s[..., None]                               # (3, n, 2)
    dw_dl = -cross2(u, e[:, None, :])
    f_end = _convergent_integrand(geometry, x, np.array([1.0]))[1][:, 0]
    jac[3:, 0] = f_end + length * ((ratio * dw_dl) @ wts)
    jac[3:, 1] = length * ((ratio * d[..., 1]) @ wts)
    jac[3:, 2] = length * ((ratio * -d[..., 0]) @ wts)
    jac[3:, 3] = length * ((ratio * s * d[..., 1]) @ wts)
    jac[3:, 4] = length * ((ratio * s * -d[..., 0]) @ wts)
    return jac


def _jacobian_exact_single(geometry, x, nodes):
    """Lean form of :func:`_jacobian_exact` for one configuration (the hot path)."""
    length, ax, ay, bx, by = x.tolist()
    a, b = x[1:3], x[3:5]
    jac = np.empty((6, 5))
    perp_p = geometry._perp_parallel
    jac[:3, 0] = 1 + perp_p @ (a + b * length)
    jac[:3, 1:3] = length * perp_p
    jac[:3, 3:5] = (0.5 * length * length) * perp_p
    perp_d0 = geometry._perp_proximal + (geometry.body_length - length) * geometry._perp_slope
    perp_e = geometry._perp_slope          # rows (e_y, -e_x)
    coeffs = np.stack([1.0 + perp_d0 @ a, length * (perp_e @ a + perp_d0 @ b),
                       (length * length) * (perp_e @ b)], axis=1)
    w = coeffs @ _quadratic_basis(nodes)
    e2 = (geometry._convergent_stretch ** 2 - 1)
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
        return _jacobian_first_order(geometry, x)
    if method == 'exact':
        return _jacobian_exact(geometry, x, nodes)
    raise KinematicsError("method must be 'first_order' or 'exact', got %r" % (method,))
