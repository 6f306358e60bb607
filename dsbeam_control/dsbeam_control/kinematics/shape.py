"""Backbone shape and tip pose: the planar closed form and 3D integration, with tip Jacobians.

Body frame R(s): dR/ds = R [u]x, dr/ds = R e_z, r(0) = 0, R(0) = I, u(s) = a + b s (no twist).

- **planar** (commuting rotations): R(s) = exp([theta(s)]x) with theta(s) = a s + b s^2 / 2.
  Exact whenever a and b are parallel (planar bending, straight included), because rotations
  about one axis commute; for other configurations it is an approximation whose error the
  benchmark measures. The tip position is the Gauss-Legendre quadrature of R(s) e_z, which
  has no division anywhere, so it is exact through b -> 0 and straight.
- **3d**: the true kinematics, integrated by a fourth-order Magnus (Lie-group) scheme with
  ``steps`` steps, Gauss quadrature of the position inside each step; or by an adaptive
  Dormand-Prince 8 solver to a tolerance (:func:`tip_pose_3d_adaptive`), the tight reference.

Tip Jacobians have shape (6, 5): rows are d(tip position) [m] and the spatial rotation change
[rad], columns d/d[L, ax, ay, bx, by].
"""

import functools
import math

import numpy as np
from scipy import integrate

from .racks import gauss_legendre
from .so3 import (
    exp_so3,
    exp_so3_single,
    hat,
    left_jacobian_single,
    rodrigues_coefficients,
    sinc,
    sinc_derivative_over_phi,
    sinc_scalar,
)
from .validation import KinematicsError

DEFAULT_PLANAR_NODES = 24
DEFAULT_STEPS = 48
_GAUSS2_T, _GAUSS2_W = gauss_legendre(2)
_STEP_POINTS = np.array([_GAUSS2_T[0], _GAUSS2_T[1], 1.0])  # two Gauss points, then the step end


# ------------------------------------------------------------------------------- planar tier
def _tangent(theta):
    """Return t = exp([theta]x) e_z for theta = (tx, ty, 0) given as (..., 2); shape (..., 3)."""
    phi = np.hypot(theta[..., 0], theta[..., 1])
    sc = sinc(phi)
    return np.stack([sc * theta[..., 1], -sc * theta[..., 0], np.cos(phi)], axis=-1)


def _theta(x, s):
    """theta(s) = a s + b s^2 / 2 for s of shape (..., n) and x of shape (..., 5) -> (..., n, 2)."""
    return x[..., None, 1:3] * s[..., None] + x[..., None, 3:5] * (s[..., None] ** 2 / 2)


def with_z(v2):
    """Vectors (..., 2) with a zero z component appended, (..., 3)."""
    return np.concatenate([v2, np.zeros(v2.shape[:-1] + (1,))], axis=-1)


def tip_pose_planar(x, nodes=DEFAULT_PLANAR_NODES):
    """Tip pose in the planar (commuting-rotation) tier.

    Parameters
    ----------
    x : ndarray, shape (5,) or (N, 5)
        Validated configuration(s).
    nodes : int
        Gauss-Legendre nodes along [0, L].

    Returns
    -------
    position : ndarray, shape (3,) or (N, 3) [m]
    rotation : ndarray, shape (3, 3) or (N, 3, 3)
    """
    if x.ndim != 1:
        return _tip_pose_planar_batch(x, nodes)
    length, ax, ay, bx, by = x.tolist()
    basis, wl = _planar_basis(nodes)
    half_l2 = 0.5 * length * length
    theta = np.array([[ax * length, bx * half_l2], [ay * length, by * half_l2]]) @ basis
    phi = np.hypot(theta[0], theta[1])
    lateral = (sinc(phi) * theta) @ wl
    position = length * np.array([lateral[1], -lateral[0], np.cos(phi) @ wl])
    return position, exp_so3_single(ax * length + bx * half_l2, ay * length + by * half_l2, 0.0)


@functools.lru_cache(maxsize=64)
def _planar_basis(nodes):
    """Rows (t, t^2) of the unit-interval Gauss nodes, and the weights: theta = C @ basis."""
    t, w = gauss_legendre(nodes)
    basis = np.stack([t, t * t])
    basis.setflags(write=False)
    return basis, w


@functools.lru_cache(maxsize=64)
def _jacobian_weights(nodes):
    """Columns (w t, w t^2 / 2) on the unit interval, shape (nodes, 2)."""
    t, w = gauss_legendre(nodes)
    out = np.stack([w * t, w * t * t], axis=1)
    out.setflags(write=False)
    return out


def _tip_pose_planar_batch(x, nodes):
    t, w = gauss_legendre(nodes)
    length = x[..., 0:1]
    s = length * t
    tangents = _tangent(_theta(x, s))
    position = np.einsum('...nk,n->...k', tangents, w) * length
    u_int = x[..., 1:3] * length + x[..., 3:5] * length ** 2 / 2
    return position, exp_so3(with_z(u_int))


def backbone_planar(x, s, nodes=DEFAULT_PLANAR_NODES):
    """Backbone positions (K, 3) and frames (K, 3, 3) at arc lengths s (K,), planar tier."""
    t, w = gauss_legendre(nodes)
    s = np.asarray(s, dtype=float)
    inner = s[:, None] * t[None, :]                         # (K, n)
    tangents = _tangent(_theta(x, inner))                    # (K, n, 3)
    positions = np.einsum('knj,n->kj', tangents, w) * s[:, None]
    thetas = _theta(x, s)                                    # (K, 2)
    return positions, exp_so3(with_z(thetas))


def tip_jacobian_planar(x, nodes=DEFAULT_PLANAR_NODES):
    """Analytic Jacobian (6, 5) of the planar tier's tip pose, for one configuration (5,)."""
    length, ax, ay, bx, by = x.tolist()
    basis, w = _planar_basis(nodes)
    half_l2 = 0.5 * length * length
    tx, ty = np.array([[ax * length, bx * half_l2], [ay * length, by * half_l2]]) @ basis
    phi = np.hypot(tx, ty)
    sc = sinc(phi)
    g = sinc_derivative_over_phi(phi)
    gx = g * tx
    # Entries of dt/dtheta, t = (sc ty, -sc tx, cos phi), at every node; both weightings at once:
    # d/da weighs by s, d/db by s^2 / 2.
    terms = np.stack([gx * ty, gx * tx + sc, g * ty * ty + sc, sc * tx, sc * ty])
    (xy_a, xx_a, yy_a, tx_a, ty_a), (xy_b, xx_b, yy_b, tx_b, ty_b) = (
        terms @ (_jacobian_weights(nodes) * [length * length, length * half_l2])).T
    jac = np.empty((6, 5))
    utx, uty = ax + bx * length, ay + by * length
    thx, thy = ax * length + bx * 0.5 * length ** 2, ay * length + by * 0.5 * length ** 2
    phi_tip = math.hypot(thx, thy)
    sc_tip = sinc_scalar(phi_tip)
    jac[:3, 0] = [sc_tip * thy, -sc_tip * thx, math.cos(phi_tip)]
    jac[:3, 1:3] = [[xy_a, yy_a], [-xx_a, -xy_a], [-tx_a, -ty_a]]
    jac[:3, 3:5] = [[xy_b, yy_b], [-xx_b, -xy_b], [-tx_b, -ty_b]]
    jl = left_jacobian_single(thx, thy, 0.0)[:, :2]  # spatial d(rot)/dU, (3, 2)
    jac[3:, 0] = jl @ np.array([utx, uty])
    jac[3:, 1:3] = jl * length
    jac[3:, 3:5] = jl * (0.5 * length * length)
    return jac


# ----------------------------------------------------------------------------------- 3D tier
def magnus_exponent(x, s0, h):
    """Fourth-order Magnus increment over [s0, s0 + h] for u = a + b s (shapes broadcast).

    For dR/ds = R [u]x with u linear in s the fourth-order Magnus exponent is
    h u(mid) - (h^3 / 12) b x u(mid); the cross term is the twist that non-parallel bending
    creates, which the planar tier leaves out.
    """
    ax, ay, bx, by = x[..., 1], x[..., 2], x[..., 3], x[..., 4]
    mid = s0 + h / 2
    ux, uy = ax + bx * mid, ay + by * mid
    out = np.empty(np.shape(mid) + (3,))
    out[..., 0] = h * ux
    out[..., 1] = h * uy
    out[..., 2] = -(h ** 3 / 12) * (bx * uy - by * ux)   # (b x u_mid) has only a z part
    return out


def _step_grid(length, s_points, steps):
    """Step boundaries covering [0, L] with every requested point on a boundary."""
    points = np.unique(np.concatenate([[0.0], np.asarray(s_points, dtype=float)]))
    grid = [0.0]
    max_step = length / steps
    for lo, hi in zip(points[:-1], points[1:], strict=True):
        n = max(1, int(np.ceil((hi - lo) / max_step - 1e-9)))
        grid.extend(np.linspace(lo, hi, n + 1)[1:])
    return np.array(grid), points


def prefix_products(mats):
    """Inclusive prefix products M_0, M_0 M_1, ... of (S, 3, 3) matrices (Hillis-Steele scan)."""
    out = mats.copy()
    shift = 1
    while shift < len(out):
        out[shift:] = out[:-shift] @ out[shift:]
        shift *= 2
    return out


def _integrate_magnus(x, grid):
    """Poses at every grid point: positions (G, 3), rotations (G, 3, 3), for one x (5,)."""
    u = x[1:3] + np.outer(grid, x[3:5])        # u = a + b s at the grid nodes: linear
    return integrate_profile(grid, u)


def _magnus_steps(x, s0, h):
    """Steps [s0, s0 + h] of u = a + b s for configurations x (K, 5), s0 and h (K,).

    Returns each step's rotation increment (K, 3, 3) and its position increment in the frame
    of the step's start (K, 3): the z column of the Magnus rotation integrated by two-point
    Gauss.
    """
    sigma = h[:, None] * _STEP_POINTS
    incr = exp_so3(magnus_exponent(x[:, None, :], s0[:, None], sigma))   # (K, 3, 3, 3)
    step = (incr[:, 0, :, 2] * _GAUSS2_W[0] + incr[:, 1, :, 2] * _GAUSS2_W[1]) * h[:, None]
    return incr[:, 2], step


def integrate_profile(s, u):
    """Poses on a grid for a curvature profile linear between grid nodes (fourth-order Magnus).

    The one integration of the backbone: the 3D tier's linear profile and the statics' loaded
    profiles both come here.

    Parameters
    ----------
    s : ndarray, shape (G,)
        Increasing arc lengths from 0 [m].
    u : ndarray, shape (G, 2)
        Curvature at the nodes [1/m].

    Returns
    -------
    positions : ndarray, shape (G, 3); rotations : ndarray, shape (G, 3, 3)
    """
    h = np.diff(s)
    slope = np.diff(u, axis=0) / h[:, None]
    # Per step the profile is a + b sigma on sigma in [0, h]: Magnus with local coordinates.
    local = np.column_stack([h, u[:-1], slope])
    incr, step_pos = _magnus_steps(local, np.zeros_like(h), h)
    rotations = np.empty((len(s), 3, 3))
    rotations[0] = np.eye(3)
    rotations[1:] = prefix_products(incr)
    positions = np.zeros((len(s), 3))
    np.cumsum(np.einsum('kij,kj->ki', rotations[:-1], step_pos), axis=0, out=positions[1:])
    return positions, rotations


@functools.lru_cache(maxsize=64)
def _unit_grid(steps):
    grid = np.linspace(0.0, 1.0, steps + 1)
    grid.setflags(write=False)
    return grid


def _check_steps(steps):
    if (isinstance(steps, bool) or not isinstance(steps, (int, np.integer))
            or not 1 <= steps <= 100000):
        raise KinematicsError('ODE step count must be an integer in [1, 100000], got %r' % (steps,))


def backbone_3d(x, s, steps=DEFAULT_STEPS):
    """Backbone positions (K, 3) and frames (K, 3, 3) at arc lengths s (K,), 3D tier."""
    _check_steps(steps)
    s = np.asarray(s, dtype=float)
    grid, points = _step_grid(x[0], s, steps)
    positions, rotations = _integrate_magnus(x, grid)
    index = np.searchsorted(grid, s)
    index = np.clip(index, 0, len(grid) - 1)
    # Each requested point is a grid point; pick the nearest to be robust to rounding.
    lower = np.clip(index - 1, 0, len(grid) - 1)
    pick = np.where(np.abs(grid[lower] - s) < np.abs(grid[index] - s), lower, index)
    return positions[pick], rotations[pick]


def tip_pose_3d(x, steps=DEFAULT_STEPS):
    """Tip pose by fourth-order Magnus integration with ``steps`` equal steps.

    Parameters
    ----------
    x : ndarray, shape (5,) or (N, 5)
        Validated configuration(s).
    steps : int

    Returns
    -------
    position : ndarray, shape (3,) or (N, 3) [m]
    rotation : ndarray, shape (3, 3) or (N, 3, 3)
    """
    _check_steps(steps)
    if x.ndim != 1:
        return _tip_pose_3d_batch(x, steps)
    if steps <= _FLOAT_STEPS:
        return _tip_pose_3d_floats(x, steps)
    positions, rotations = _integrate_magnus(x, x[0] * _unit_grid(steps))
    return positions[-1], rotations[-1]


# Magnus steps of the 3D tip, chosen per configuration: the fourth-order error is measured to
# follow 0.006 L^4 |b| max|u| / steps^4 (exact for b = 0), so steps = L (1.2e4 |b| max|u|)^(1/4)
# keeps it near 5e-7 m (a fifteenth of an encoder count), between 2 and 16 steps (the strongest
# 3D bends reach the cap with 4e-7 m). Planar configurations take the exact closed form.
SHAPE_MAX_STEPS = 16


def shape_steps(x):
    """Magnus steps for the tip of configuration x (5,) to about 5e-7 m."""
    length, ax, ay, bx, by = (float(v) for v in x)
    b = math.hypot(bx, by)
    u = max(math.hypot(ax, ay), math.hypot(ax + bx * length, ay + by * length))
    return int(min(SHAPE_MAX_STEPS, max(2, math.ceil(length * (1.2e4 * b * u) ** 0.25))))


def _tip_pose_3d_batch(x, steps):
    """tip_pose_3d of (N, 5) configurations: integrate_profile's steps, vectorised over N."""
    h = x[:, 0] / steps
    rotations = np.broadcast_to(np.eye(3), (len(x), 3, 3)).copy()
    positions = np.zeros((len(x), 3))
    for k in range(steps):
        incr, step = _magnus_steps(x, k * h, h)
        positions += np.einsum('nij,nj->ni', rotations, step)
        rotations = rotations @ incr
    return positions, rotations


# Up to this many steps the tip is integrated in plain floats: the same method as
# integrate_profile, without numpy's per-call cost (measured here: 8 steps in about a third of
# the time). The simulator evaluates its arm every servo step with few steps.
_FLOAT_STEPS = 16
_G1, _G2 = float(_GAUSS2_T[0]), float(_GAUSS2_T[1])
_W1, _W2 = float(_GAUSS2_W[0]), float(_GAUSS2_W[1])


def _magnus_floats(ax, ay, bx, by, s0, h):
    mid = s0 + h / 2
    ux, uy = ax + bx * mid, ay + by * mid
    return h * ux, h * uy, -(h * h * h / 12) * (bx * uy - by * ux)


def _tip_pose_3d_floats(x, steps):
    """tip_pose_3d in float arithmetic: R = I + a [w]x + b ([w]x)^2 per Magnus increment."""
    length, ax, ay, bx, by = (float(v) for v in x)
    h = length / steps
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    gauss = ((_G1 * h, _W1 * h), (_G2 * h, _W2 * h))
    for k in range(steps):
        s0 = k * h
        # Position increment in the step frame: 2-point Gauss of the z column of E(sigma).
        lx = ly = lz = 0.0
        for sigma, weight in gauss:
            wx, wy, wz = _magnus_floats(ax, ay, bx, by, s0, sigma)
            sq = wx * wx + wy * wy + wz * wz
            a, b = rodrigues_coefficients(math.sqrt(sq))
            lx += weight * (a * wy + b * wx * wz)
            ly += weight * (b * wy * wz - a * wx)
            lz += weight * (1 + b * (wz * wz - sq))
        px += r00 * lx + r01 * ly + r02 * lz
        py += r10 * lx + r11 * ly + r12 * lz
        pz += r20 * lx + r21 * ly + r22 * lz
        wx, wy, wz = _magnus_floats(ax, ay, bx, by, s0, h)
        sq = wx * wx + wy * wy + wz * wz
        a, b = rodrigues_coefficients(math.sqrt(sq))
        bxy, bxz, byz = b * wx * wy, b * wx * wz, b * wy * wz
        e00, e01, e02 = 1 + b * (wx * wx - sq), bxy - a * wz, bxz + a * wy
        e10, e11, e12 = bxy + a * wz, 1 + b * (wy * wy - sq), byz - a * wx
        e20, e21, e22 = bxz - a * wy, byz + a * wx, 1 + b * (wz * wz - sq)
        r00, r01, r02 = (r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21,
                         r00 * e02 + r01 * e12 + r02 * e22)
        r10, r11, r12 = (r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21,
                         r10 * e02 + r11 * e12 + r12 * e22)
        r20, r21, r22 = (r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21,
                         r20 * e02 + r21 * e12 + r22 * e22)
    return np.array([px, py, pz]), np.array([[r00, r01, r02], [r10, r11, r12],
                                             [r20, r21, r22]])


def tip_pose_3d_adaptive(x, rtol=1e-12):
    """Tip pose by adaptive DOP853 integration of (r, R) to relative tolerance ``rtol``."""
    if not (isinstance(rtol, float) and 1e-14 <= rtol <= 1e-3):
        raise KinematicsError('ODE tolerance must be a float in [1e-14, 1e-3], got %r' % (rtol,))
    a = with_z(x[1:3])
    b = with_z(x[3:5])

    def rhs(s, y):
        rot = y[3:].reshape(3, 3)
        return np.concatenate([rot[:, 2], (rot @ hat(a + b * s)).ravel()])

    y0 = np.concatenate([np.zeros(3), np.eye(3).ravel()])
    sol = integrate.solve_ivp(rhs, (0.0, x[0]), y0, method='DOP853', rtol=rtol,
                              atol=rtol * 1e-3)
    y = sol.y[:, -1]
    return y[:3], y[3:].reshape(3, 3)


@functools.lru_cache(maxsize=64)
def _simpson_grid(steps):
    """Equally spaced points of [0, 1] and their composite Simpson weights (steps even)."""
    w = np.ones(steps + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    w /= 3 * steps
    t = np.linspace(0.0, 1.0, steps + 1)
    for arr in (t, w):
        arr.setflags(write=False)
    return t, w


def _cross(p, q):
    """Row-wise cross product of (..., 3) arrays (np.cross costs more for small arrays)."""
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[..., 0] = p[..., 1] * q[..., 2] - p[..., 2] * q[..., 1]
    out[..., 1] = p[..., 2] * q[..., 0] - p[..., 0] * q[..., 2]
    out[..., 2] = p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]
    return out


def tip_jacobian_3d(x, steps=DEFAULT_STEPS):
    """Analytic Jacobian (6, 5) of the true tip pose (see :func:`tip_pose_and_jacobian_3d`)."""
    return tip_pose_and_jacobian_3d(x, steps)[2]


def tip_pose_and_jacobian_3d(x, steps=DEFAULT_STEPS):
    """Tip pose and its analytic Jacobian (6, 5) from one integration: ((3,), (3, 3), (6, 5)).

    A change du(s) rotates the tip (spatially) by int R(s) du ds and moves it by
    int (R(s) du) x (r(L) - r(s)) ds. Both integrals use composite Simpson weights on the
    Magnus grid (fourth order, like the integrator); ``steps`` is rounded up to even.
    """
    _check_steps(steps)
    steps += steps % 2
    length = x[0]
    t, w_unit = _simpson_grid(steps)
    s = length * t
    positions, rotations = _integrate_magnus(x, s)
    w = w_unit * length
    r_tip, rot_tip = positions[-1], rotations[-1]
    ex, ey = rotations[:, :, 0], rotations[:, :, 1]          # R(s) e_x, R(s) e_y: (G, 3)
    lever = r_tip - positions
    jac = np.empty((6, 5))
    u_tip = with_z(x[1:3] + x[3:5] * length)
    jac[:3, 0] = rot_tip[:, 2]
    jac[3:, 0] = rot_tip @ u_tip
    dpos_x, dpos_y = _cross(ex, lever), _cross(ey, lever)
    ws = w * s
    jac[:3, 1], jac[:3, 2] = w @ dpos_x, w @ dpos_y
    jac[:3, 3], jac[:3, 4] = ws @ dpos_x, ws @ dpos_y
    jac[3:, 1], jac[3:, 2] = w @ ex, w @ ey
    jac[3:, 3], jac[3:, 4] = ws @ ex, ws @ ey
    return r_tip, rot_tip, jac
