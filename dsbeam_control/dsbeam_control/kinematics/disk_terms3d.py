"""The terms of the 3D disk-resolved statics: rod bays, backbone joints and point loads.

Each term is a scalar of its local unknowns (energy, or multipliers times constraints), written
once in CasADi's symbolic form; its gradient and Hessian come from CasADi's automatic
differentiation, exact, and every term of a kind is evaluated at once (a CasADi map). See
:mod:`.disk_spatial` for the model.

A disk's rotation is R0 exp([phi]x), R0 a constant of the term (the model's current rotation)
and phi the unknown increment, zero wherever the model evaluates a term (it moves R0 on after
every Newton step): exp is expanded to second order, which gives the value, gradient and
Hessian at phi = 0 exactly, at a fraction of the cost. A joint's rotation vector w is an
unknown itself (its z part is the twist); its sin(theta)/theta and (1 - cos theta)/theta^2 are
series in theta^2 (smooth through theta = 0, where the closed forms' derivatives are 0/0),
exact to rounding for theta <= SERIES_LIMIT.
"""

from functools import lru_cache

import casadi as ca
import numpy as np

from .disk_terms import bay_matrices

SERIES_LIMIT = 1.6          # [rad] the series below are exact to 1e-16 up to this angle
_TERMS = 11


def _series(theta2, offset):
    """sum_n (-1)^n theta^(2n) / (2n + offset)!, by Horner's rule in theta^2."""
    coefficients = []
    factorial = float(np.prod(np.arange(1, offset + 1), dtype=float))
    for n in range(_TERMS):
        coefficients.append((-1) ** n / factorial)
        factorial *= (2 * n + offset + 1) * (2 * n + offset + 2)
    value = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        value = c + theta2 * value
    return value


def _hat(v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]),
                      ca.horzcat(-v[1], v[0], 0))


def rotation(phi):
    """exp([phi]x) as a CasADi expression (3, 3), |phi| <= SERIES_LIMIT."""
    theta2 = ca.dot(phi, phi)
    k = _hat(phi)
    return ca.SX.eye(3) + _series(theta2, 1) * k + _series(theta2, 2) * (k @ k)


def moved(r0, phi):
    """R0 exp([phi]x) to second order in phi: exact in value, gradient and Hessian at 0."""
    k = _hat(phi)
    return r0 @ (ca.SX.eye(3) + k + 0.5 * (k @ k))


def _matrix(flat):
    """A (3, 3) CasADi matrix from 9 row-major entries."""
    return ca.vertcat(*[ca.horzcat(*[flat[3 * i + j] for j in range(3)]) for i in range(3)])


def _evaluate(function, local, constants):
    """Evaluate a mapped term function; outputs as arrays with the term first."""
    n = local.shape[0]
    outs = function(local.T, constants.T)
    arrays = []
    for out in outs:
        a = np.asarray(out)
        rows = a.shape[0]
        width = a.shape[1] // n
        arrays.append(a.reshape(rows, n, width).transpose(1, 0, 2).squeeze(-1)
                      if width == 1 else a.reshape(rows, n, width).transpose(1, 0, 2))
    return arrays


class TermFunctions:
    """The mapped term functions for n terms of a kind; ``__call__(local, constants)``."""

    def __init__(self, function, count):
        self.count = count
        self.function = function.map(count) if count > 1 else function

    def __call__(self, local, constants):
        """Outputs for local (n, l) and constants (n, c): arrays with the term first."""
        return _evaluate(self.function, np.asarray(local, float), np.asarray(constants, float))


def _with_derivatives(name, v, c, scalar, extra=()):
    grad = ca.gradient(scalar, v)
    hess = ca.hessian(scalar, v)[0]
    return ca.Function(name, [v, c], [grad, hess, *extra])


# ---------------------------------------------------------------------------------- bays
BAY_FIXED = 21       # local unknowns of a bay before its inner nodes (the tension is last)


@lru_cache(maxsize=8)
def bay_function(m):
    """One rod bay of m Hermite elements in its two bending planes.

    Local unknowns (21 + 4 (m - 1) + 1): p_A (3), phi_A (3), delta_A (2), p_B, phi_B, delta_B,
    gamma_A (2), gamma_B (2), the slide e, the inner nodes ((w / l, psi) in plane 1, then in
    plane 2), the rod's tension T. Constants (25): the hole offsets d_A, d_B (x, y) in their
    disks, the slope (x, y) by which the slide moves the guide's hole, the rod's EI, and the
    disks' rotations R0_A, R0_B (row-major).

    The rod leaves hole A along R_A (gamma_A, 1) and reaches hole B along R_B (gamma_B, 1). Its
    chord D = H_B - H_A carries a corotational frame: t = D / c, e1 disk A's x axis made normal
    to t, e2 = t x e1; in plane i the end slopes are atan2(tau . e_i, tau . t), and with the
    inner nodes they make U_i as in :func:`.disk_terms.bay_matrices`: bending energy
    EI m / c 1/2 sum U_i^T B U_i, length c + c / m 1/2 sum U_i^T G U_i. The term is the energy
    plus T times the length; outputs gradient, Hessian, length.
    """
    inner = 2 * (m - 1)
    v = ca.SX.sym('v', BAY_FIXED + 2 * inner + 1)
    c = ca.SX.sym('c', 25)
    b_form, g_form = (ca.DM(a) for a in bay_matrices(m))
    pa, phia, dla = v[0:3], v[3:6], v[6:8]
    pb, phib, dlb = v[8:11], v[11:14], v[14:16]
    gma, gmb, slide = v[16:18], v[18:20], v[20]
    sub = v[BAY_FIXED:BAY_FIXED + 2 * inner]
    tension = v[-1]
    ra, rb = moved(_matrix(c[7:16]), phia), moved(_matrix(c[16:25]), phib)
    hole_a = pa + ra @ ca.vertcat(c[0:2] + dla, 0) - ca.vertcat(c[4:6] * slide, 0)
    hole_b = pb + rb @ ca.vertcat(c[2:4] + dlb, 0)
    chord = hole_b - hole_a
    length_c = ca.sqrt(ca.dot(chord, chord))
    t = chord / length_c
    ref = ra[:, 0]
    e1 = ref - ca.dot(ref, t) * t
    e1 = e1 / ca.sqrt(ca.dot(e1, e1))
    e2 = ca.cross(t, e1)
    tau_a = ra @ ca.vertcat(gma, 1)
    tau_b = rb @ ca.vertcat(gmb, 1)
    qb = 0
    qg = 0
    for i, e in enumerate((e1, e2)):
        u = ca.vertcat(ca.atan2(ca.dot(tau_a, e), ca.dot(tau_a, t)),
                       ca.atan2(ca.dot(tau_b, e), ca.dot(tau_b, t)),
                       sub[i * inner:(i + 1) * inner])
        qb += 0.5 * ca.dot(u, b_form @ u)
        qg += 0.5 * ca.dot(u, g_form @ u)
    length = length_c + length_c / m * qg
    scalar = c[6] * m / length_c * qb + tension * length
    return _with_derivatives('bay3d_%d' % m, v, c, scalar, (length,))


# -------------------------------------------------------------------------------- joints
@lru_cache(maxsize=1)
def joint_function():
    """The term lambda . c of one rolling-contact joint between stations k and k + 1.

    Local unknowns (22): p_k (3), phi_k (3), p_k+1, phi_k+1, the joint's rotation vector w (3,
    in station k's frame; its z part the twist), the slide e, lambda (6). Constants (20): the
    segment length h (the first one's grows by e), the rolling radius r, the stations'
    rotations R0_k, R0_k+1 (row-major). Constraints:
    p_k+1 = p_k + h/2 (R_k + R_k+1) e_z + r R_k (w_xy x e_z), and R_k+1 = R_k exp(w) as the
    vector part of exp(w)^T R_k^T R_k+1 (zero when they agree). Outputs gradient, Hessian and
    the constraint values (6).
    """
    v = ca.SX.sym('v', 22)
    c = ca.SX.sym('c', 20)
    p0, r0 = v[0:3], moved(_matrix(c[2:11]), v[3:6])
    p1, r1 = v[6:9], moved(_matrix(c[11:20]), v[9:12])
    w = v[12:15]
    h = c[0] + v[15]
    ez = ca.DM([0, 0, 1])
    roll = ca.vertcat(w[1], -w[0], 0)
    position = p0 + h / 2 * (r0 @ ez + r1 @ ez) + c[1] * (r0 @ roll) - p1
    error = rotation(w).T @ r0.T @ r1
    turn = 0.5 * ca.vertcat(error[2, 1] - error[1, 2], error[0, 2] - error[2, 0],
                            error[1, 0] - error[0, 1])
    cons = ca.vertcat(position, turn)
    scalar = ca.dot(v[16:22], cons)
    return _with_derivatives('joint3d', v, c, scalar, (cons,))


# --------------------------------------------------------------------------------- loads
@lru_cache(maxsize=1)
def load_function():
    """-F . (p + lever R e_z): a force F at lever along a station's axis.

    Local unknowns (6): p, phi of the station. Constants (13): F (3) [N], lever [m], the
    station's rotation R0 (row-major).
    """
    v = ca.SX.sym('v', 6)
    c = ca.SX.sym('c', 13)
    point = v[0:3] + c[3] * (moved(_matrix(c[4:13]), v[3:6]) @ ca.DM([0, 0, 1]))
    return _with_derivatives('load3d', v, c, -ca.dot(c[0:3], point))
