"""The terms of the disk-resolved statics, vectorised: rod bays and backbone joints.

Each function takes the local unknowns of every term at once and returns their gradients and
Hessians in those local unknowns (the model scatters them into its sparse system); see
:mod:`.disk_statics` for the model itself.
"""

import dataclasses
from functools import lru_cache

import numpy as np
import scipy.linalg


@dataclasses.dataclass(frozen=True)
class BayConstants:
    """The constants of the bays: offsets, out-of-plane runs, the slide's slope, the forms."""

    d_a: np.ndarray      # (B,) in-plane hole offsets at the bay's start and end [m]
    d_b: np.ndarray
    dx: np.ndarray       # (B,) out-of-plane run of the rod over the bay [m]
    eslope: np.ndarray   # (B,) d'_y for the guide's bays (its hole follows the slide), else 0
    ei: float            # one rod's bending stiffness [N m^2]
    m: int               # elements per bay
    bt: np.ndarray       # bending and bow forms in (alpha, gamma_A, gamma_B, inner nodes)
    gt: np.ndarray


@lru_cache(maxsize=16)
def bay_matrices(m):
    """Constant bending (B) and bow (G) forms of a bay of m Hermite elements, pinned ends.

    In U = (psi_A, psi_B, w_1 / l, psi_1, ..., w_{m-1} / l, psi_{m-1}), l = c / m: bending
    energy EI / l * 1/2 U^T B U, bow length l * 1/2 U^T G U. Returns read-only (2m, 2m) arrays.
    """
    kb = np.array([[12, 6, -12, 6], [6, 4, -6, 2], [-12, -6, 12, -6], [6, 2, -6, 4]], float)
    kg = np.array([[36, 3, -36, 3], [3, 4, -3, -1], [-36, -3, 36, -3], [3, -1, -3, 4]]) / 30.0
    # Nodal (w, psi) of node i in U; the end deflections are zero (index None).
    def slot(i):
        if i == 0:
            return (None, 0)
        if i == m:
            return (None, 1)
        return (2 * i, 2 * i + 1)
    b = np.zeros((2 * m, 2 * m))
    g = np.zeros((2 * m, 2 * m))
    for e in range(m):
        dofs = slot(e) + slot(e + 1)
        for r, dr in enumerate(dofs):
            for c, dc in enumerate(dofs):
                if dr is not None and dc is not None:
                    b[dr, dc] += kb[r, c]
                    g[dr, dc] += kg[r, c]
    for arr in (b, g):
        arr.setflags(write=False)
    return b, g


@lru_cache(maxsize=16)
def pinned_bay_factor(m):
    """P_cr c^2 / EI of a pinned bay of m elements (pi^2 in the limit of many elements)."""
    b, g = bay_matrices(m)
    return float(m * m * scipy.linalg.eigh(b, g, eigvals_only=True)[0])


def smooth_ramp(x, width):
    """max(x, 0) rounded on [-width, width] by (x + width)^2 / (4 width): value, slope, bend.

    Exactly zero below -width (nothing pushes inside the play) and x above width.
    """
    inside = np.abs(x) < width
    value = np.where(x >= width, x, np.where(inside, (x + width) ** 2 / (4 * width), 0.0))
    slope = np.where(x >= width, 1.0, np.where(inside, (x + width) / (2 * width), 0.0))
    bend = np.where(inside, 1.0 / (2 * width), 0.0)
    return value, slope, bend


def bay_terms(v, tension, consts, want_hessian=True):
    """Energy, gradient, Hessian and length of every rod bay, vectorised over the bays.

    Parameters
    ----------
    v : ndarray (B, 12 + 2(m-1))
        Local unknowns of each bay: p_A (y, z), theta_A, delta_A, p_B, theta_B, delta_B,
        gamma_A, gamma_B, the slide e, the inner nodes' (w / l, psi), the rod's tension.
    tension : ndarray (B,)
        The rod's tension (zero for a free rod) [N].
    consts : BayConstants

    Returns
    -------
    energy (B,), gradient (B, n), Hessian (B, n, n) or None, length (B,) [m]
    """
    m = consts.m
    nb, nloc = v.shape
    pa, tha, dla = v[:, 0:2], v[:, 2], v[:, 3]
    pb, thb, dlb = v[:, 4:6], v[:, 6], v[:, 7]
    e = v[:, 10]
    eta_rest = v[:, 8:10], v[:, 11:11 + 2 * (m - 1)]
    oa, ob = consts.d_a + dla, consts.d_b + dlb
    na = np.stack([np.cos(tha), -np.sin(tha)], 1)
    ta = np.stack([np.sin(tha), np.cos(tha)], 1)
    nbv = np.stack([np.cos(thb), -np.sin(thb)], 1)
    tb = np.stack([np.sin(thb), np.cos(thb)], 1)
    dvec = pb + ob[:, None] * nbv - pa - oa[:, None] * na
    dvec[:, 0] += consts.eslope * e
    c = np.hypot(dvec[:, 0], dvec[:, 1])
    # The chord's angle on the branch of disk A's angle: continuous however far the arm
    # curls (a plain arctan2 jumps by 2 pi past +-pi).
    ca, sa = np.cos(tha), np.sin(tha)
    alpha = tha + np.arctan2(ca * dvec[:, 0] - sa * dvec[:, 1],
                             sa * dvec[:, 0] + ca * dvec[:, 1])
    tc = dvec / c[:, None]
    nc = np.stack([tc[:, 1], -tc[:, 0]], 1)
    eta = np.column_stack([alpha, eta_rest[0], eta_rest[1]])
    bt_eta = eta @ consts.bt
    gt_eta = eta @ consts.gt
    qb = 0.5 * np.sum(eta * bt_eta, 1)
    qg = 0.5 * np.sum(eta * gt_eta, 1)
    a = consts.ei * m
    sq = np.sqrt(c * c + consts.dx ** 2)
    length = sq + c / m * qg
    energy = a / c * qb + tension * length
    f_c = -a / c ** 2 * qb + tension * (c / sq + qg / m)
    f_eta = (a / c)[:, None] * bt_eta + (tension * c / m)[:, None] * gt_eta
    # Jacobian of D (2 x nloc) per bay.
    jd = np.zeros((nb, 2, nloc))
    jd[:, :, 0:2] = -np.eye(2)
    jd[:, :, 2] = oa[:, None] * ta
    jd[:, :, 3] = -na
    jd[:, :, 4:6] = np.eye(2)
    jd[:, :, 6] = -ob[:, None] * tb
    jd[:, :, 7] = nbv
    jd[:, 0, 10] = consts.eslope
    jc = (tc[:, None, :] @ jd)[:, 0]
    ja = (nc[:, None, :] @ jd)[:, 0] / c[:, None]
    n_eta = eta.shape[1]
    # Y = (c, alpha, gamma_A, gamma_B, sub..., T): its Jacobian in the local x.
    jy = np.zeros((nb, n_eta + 2, nloc))
    jy[:, 0] = jc
    jy[:, 1] = ja
    jy[:, 2, 8] = 1
    jy[:, 3, 9] = 1
    for i in range(2 * (m - 1)):
        jy[:, 4 + i, 11 + i] = 1
    jy[:, -1, -1] = 1
    f_y = np.column_stack([f_c, f_eta, length])
    grad = (f_y[:, None, :] @ jy)[:, 0]
    if not want_hessian:
        return energy, grad, None, length
    hy = np.zeros((nb, n_eta + 2, n_eta + 2))
    hy[:, 0, 0] = 2 * a / c ** 3 * qb + tension * consts.dx ** 2 / sq ** 3
    f_ceta = -(a / c ** 2)[:, None] * bt_eta + (tension / m)[:, None] * gt_eta
    hy[:, 0, 1:1 + n_eta] = f_ceta
    hy[:, 1:1 + n_eta, 0] = f_ceta
    hy[:, 1:1 + n_eta, 1:1 + n_eta] = ((a / c)[:, None, None] * consts.bt
                                       + (tension * c / m)[:, None, None] * consts.gt)
    f_ct = c / sq + qg / m
    f_etat = (c / m)[:, None] * gt_eta
    hy[:, 0, -1] = hy[:, -1, 0] = f_ct
    hy[:, 1:1 + n_eta, -1] = f_etat
    hy[:, -1, 1:1 + n_eta] = f_etat
    jyt = np.swapaxes(jy, 1, 2)
    hess = jyt @ hy @ jy
    # Curvature of c(D(x)) and alpha(D(x)): through D's own second derivatives and D's.
    hc_d = np.einsum('bi,bj->bij', nc, nc) / c[:, None, None]
    ha_d = -(np.einsum('bi,bj->bij', tc, nc) + np.einsum('bi,bj->bij', nc, tc)) / (
        c ** 2)[:, None, None]
    w = f_c[:, None, None] * hc_d + f_eta[:, 0][:, None, None] * ha_d
    hess += np.swapaxes(jd, 1, 2) @ w @ jd
    # D's second derivatives: theta_A^2 -> oa n_A, theta_A delta_A -> t_A; at B the negatives.
    gd = f_c[:, None] * tc + f_eta[:, 0][:, None] * nc / c[:, None]     # dE/dD
    s_aa = np.sum(gd * na, 1) * oa
    s_ad = np.sum(gd * ta, 1)
    s_bb = -np.sum(gd * nbv, 1) * ob
    s_bd = -np.sum(gd * tb, 1)
    hess[:, 2, 2] += s_aa
    hess[:, 2, 3] += s_ad
    hess[:, 3, 2] += s_ad
    hess[:, 6, 6] += s_bb
    hess[:, 6, 7] += s_bd
    hess[:, 7, 6] += s_bd
    return energy, grad, hess, length



def joint_terms(v, h, r):
    """Gradient, Hessian and value of the joint constraints lambda . c_k, vectorised.

    Parameters
    ----------
    v : ndarray (K, 9)
        p_k (y, z), theta_k, p_k+1, theta_k+1, the slide e (the first joint's), lambda_k (2).
    h : ndarray (K,)
        Segment lengths [m] (the first one's grows with e).
    r : float
        Rolling radius [m].
    """
    k = len(v)
    p0, th0, p1, th1, e, lam = v[:, 0:2], v[:, 2], v[:, 3:5], v[:, 5], v[:, 6], v[:, 7:9]
    h = h + np.where(np.arange(k) == 0, e, 0.0)
    t0 = np.stack([np.sin(th0), np.cos(th0)], 1)
    n0 = np.stack([np.cos(th0), -np.sin(th0)], 1)
    t1 = np.stack([np.sin(th1), np.cos(th1)], 1)
    n1 = np.stack([np.cos(th1), -np.sin(th1)], 1)
    dth = th1 - th0
    cons = p0 + (h / 2)[:, None] * (t0 + t1) + (r * dth)[:, None] * n0 - p1
    dc = np.zeros((k, 2, 9))
    dc[:, :, 0:2] = np.eye(2)
    dc[:, :, 2] = (h / 2 - r)[:, None] * n0 - (r * dth)[:, None] * t0
    dc[:, :, 3:5] = -np.eye(2)
    dc[:, :, 5] = (h / 2)[:, None] * n1 + r * n0
    dc[:, :, 6] = (t0 + t1) / 2
    grad = np.einsum('bi,bin->bn', lam, dc)
    grad[:, 7:9] = cons
    hess = np.zeros((k, 9, 9))
    hess[:, 7:9, :] = dc
    hess[:, :, 7:9] = np.swapaxes(dc, 1, 2)
    l0 = lambda vec: np.sum(lam * vec, 1)                                    # noqa: E731
    hess[:, 2, 2] = l0(-(h / 2 - 2 * r)[:, None] * t0 - (r * dth)[:, None] * n0)
    hess[:, 2, 5] = hess[:, 5, 2] = l0(-r * t0)
    hess[:, 5, 5] = l0(-(h / 2)[:, None] * t1)
    hess[:, 2, 6] = hess[:, 6, 2] = l0(n0 / 2)
    hess[:, 5, 6] = hess[:, 6, 5] = l0(n1 / 2)
    return grad, hess, cons
