"""Inverse kinematics: a tip target (position plus pointing direction) to a configuration.

Five degrees of freedom, five unknowns (L, a, b). Damped least squares (Levenberg-Marquardt) on
the residual [p(x) - p*, (t(x) - d*) * L_ref] with the tier's analytic tip Jacobian, a warm
start from a seed (or a constant-curvature arc through the target), and projection onto the
arm's limits after every step (L clipped to its range, u scaled back inside the bend limit).
A target the arm cannot reach ends with ``converged = False`` and the closest pose found.
"""

import dataclasses
import math

import numpy as np

from .configuration import as_config_vector, configuration_problem
from .tiers import DEFAULT_TIER, make_tier
from .validation import KinematicsError, finite_array

_DIRECTION_LENGTH = 0.1  # [m]: weight of the direction residual against the position residual


@dataclasses.dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`.

    Attributes
    ----------
    x : ndarray, shape (5,)
        Solution, or the closest valid configuration found.
    converged : bool
    position_error : float
        |p(x) - p*| [m].
    direction_error : float
        Angle between t(x) and d* [rad].
    iterations : int
    position : ndarray, shape (3,)
    rotation : ndarray, shape (3, 3)
        The pose x reaches.
    message : str
    """

    x: np.ndarray
    converged: bool
    position_error: float
    direction_error: float
    iterations: int
    position: np.ndarray
    rotation: np.ndarray
    message: str


def arc_guess(geometry, position):
    """Constant-curvature arc from the base, tangent to z, ending at ``position``; shape (5,)."""
    lateral = np.hypot(position[0], position[1])
    dist_sq = float(position @ position)
    if lateral < 1e-9 * max(dist_sq, 1e-30) ** 0.5 or position[2] <= 0:
        length = float(np.clip(np.linalg.norm(position), geometry.length_min,
                               geometry.length_max))
        return np.array([length, 0.0, 0.0, 0.0, 0.0])
    kappa = 2 * lateral / dist_sq
    angle = 2 * np.arctan2(lateral, position[2])
    length = float(np.clip(angle / kappa, geometry.length_min, geometry.length_max))
    # The tangent turns towards +x for u_y > 0 and towards -y for u_x > 0 (model.md section 2).
    a = kappa * np.array([-position[1], position[0]]) / lateral
    return _project(geometry, np.array([length, a[0], a[1], 0.0, 0.0]))


def fallback_starts(geometry, position):
    """Return further deterministic starts, tried only when the first ones fail.

    A coarse grid of lengths and constant bends towards the target's side, plus S-shaped bends.
    """
    azimuth = np.arctan2(position[1], position[0]) if np.hypot(position[0], position[1]) > 0 else 0
    # Curvature direction whose bending turns the tangent towards the azimuth.
    towards = np.array([-np.sin(azimuth), np.cos(azimuth)])
    kmax = geometry.max_curvature
    starts = []
    for length in np.linspace(geometry.length_min, geometry.length_max, 4)[1:]:
        for frac in (0.15, 0.45, 0.8):
            starts.append([length, *(frac * kmax * towards), 0.0, 0.0])
        starts.append([length, *(-0.6 * kmax * towards), *(1.5 * kmax / length * towards)])
    return [_project(geometry, np.array(x, dtype=float)) for x in starts]


def _project(geometry, x):
    """Clip L into its range and scale u back inside the bend limit (pure-Python arithmetic)."""
    length, ax, ay, bx, by = x.tolist()
    length = min(max(length, geometry.length_min), geometry.length_max)
    ratio = geometry.rack_circumradius * max(math.hypot(ax, ay),
                                             math.hypot(ax + bx * length, ay + by * length))
    scale = geometry.bend_limit / ratio * (1 - 1e-9) if ratio > geometry.bend_limit else 1.0
    return np.array([length, ax * scale, ay * scale, bx * scale, by * scale])


def _errors(position, rotation, target_p, target_d):
    dx, dy, dz = (position - target_p).tolist()
    tx, ty, tz = rotation[:, 2].tolist()
    px, py, pz = target_d.tolist()
    cos_angle = tx * px + ty * py + tz * pz
    sin_angle = math.sqrt((ty * pz - tz * py) ** 2 + (tz * px - tx * pz) ** 2
                          + (tx * py - ty * px) ** 2)
    return math.sqrt(dx * dx + dy * dy + dz * dz), math.atan2(sin_angle, cos_angle)


def _tangent_rows(rotation_rows, tangent):
    """Rows of d(tangent)/dx from the spatial rotation rows: (d phi) x t, shape (3, 5)."""
    wx, wy, wz = rotation_rows
    tx, ty, tz = tangent.tolist()
    return np.array([wy * tz - wz * ty, wz * tx - wx * tz, wx * ty - wy * tx])


def validate_target(position, direction):
    """Return the target position (3,) [m] and unit direction (3,), or raise KinematicsError."""
    p = finite_array('target position', position, (3,))
    d = finite_array('target direction', direction, (3,))
    # Scale by the largest component first: the norm of (1e300, 1e300, 1e300) overflows to inf
    # and of (1e-200, 0, 0) underflows to 0, though both are good directions.
    peak = np.max(np.abs(d))
    if peak == 0.0:
        raise KinematicsError('target direction must be a non-zero vector, got %s' % d)
    d = d / peak
    return p, d / np.linalg.norm(d)


def solve_ik(geometry, position, direction, tier=DEFAULT_TIER, seed=None, position_tol=1e-9,
             direction_tol=1e-9, max_iterations=60):
    """Find (L, a, b) whose tip reaches ``position`` pointing along ``direction``.

    Parameters
    ----------
    geometry : ArmGeometry
    position : array_like, shape (3,)
        Target tip position in dsbeam_base [m].
    direction : array_like, shape (3,)
        Target tip tangent (any non-zero length).
    tier : str or Tier
        Tip model to invert.
    seed : Configuration or array_like (5,), optional
        Warm start; a seed outside the limits is projected onto them.
    position_tol, direction_tol : float
        Convergence thresholds [m], [rad].

    Returns
    -------
    IKResult
    """
    target_p, target_d = validate_target(position, direction)
    model = make_tier(tier) if isinstance(tier, str) else tier
    def starts():
        # Lazily: the fallback grid costs time only when the first starts fail.
        if seed is not None:
            yield _project(geometry, as_config_vector(seed))
        yield arc_guess(geometry, target_p)
        yield from fallback_starts(geometry, target_p)

    best = None
    total_iterations = 0
    for start in starts():
        result = _levenberg_marquardt(geometry, model, start, target_p, target_d, position_tol,
                                      direction_tol, max_iterations)
        total_iterations += result.iterations
        if best is None or _cost(result) < _cost(best):
            best = result
        if result.converged:
            break
    return dataclasses.replace(best, iterations=total_iterations)


def _cost(result):
    return result.position_error ** 2 + (result.direction_error * _DIRECTION_LENGTH) ** 2


def _levenberg_marquardt(geometry, model, x, target_p, target_d, position_tol, direction_tol,
                         max_iterations):
    def evaluate(xx):
        # Pose and Jacobian together: an accepted trial point needs its Jacobian next.
        p, rot, jt = model.tip_pose_and_jacobian_kernel(geometry, xx)
        res = np.concatenate([p - target_p, (rot[:, 2] - target_d) * _DIRECTION_LENGTH])
        jac = np.vstack([jt[:3], _tangent_rows(jt[3:], rot[:, 2]) * _DIRECTION_LENGTH])
        return p, rot, res, jac

    p, rot, res, jac = evaluate(x)
    cost = res @ res
    damping = 1e-6
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - reported after the loop
        pos_err, dir_err = _errors(p, rot, target_p, target_d)
        if pos_err <= position_tol and dir_err <= direction_tol:
            iterations -= 1
            break
        jtj = jac.T @ jac
        grad = jac.T @ res
        improved = False
        while damping < 1e12:
            step = np.linalg.solve(jtj + damping * (np.diag(np.diag(jtj)) + 1e-12 * np.eye(5)),
                                   -grad)
            x_new = _project(geometry, x + step)
            p_new, rot_new, res_new, jac_new = evaluate(x_new)
            cost_new = res_new @ res_new
            if cost_new < cost:
                damping = max(damping / 10, 1e-12)
                improved = True
                break
            damping *= 10
        if not improved:
            break  # no descent left: a local minimum of the (projected) problem
        moved = np.max(np.abs(x_new - x))
        x, p, rot, res, jac, cost = x_new, p_new, rot_new, res_new, jac_new, cost_new
        if moved < 1e-15:
            break
    pos_err, dir_err = _errors(p, rot, target_p, target_d)
    converged = pos_err <= position_tol and dir_err <= direction_tol and not configuration_problem(
        geometry, x)
    message = ('converged' if converged else
               'target not reached: closest pose found is %.3g m and %.3g rad away'
               % (pos_err, dir_err))
    return IKResult(x, converged, pos_err, dir_err, iterations, p, rot, message)


def solve_ik_planar(geometry, position, tip_angle, plane_angle=np.pi / 2, **kwargs):
    """Planar IK: in-plane tip position (lateral, z) [m] and tip angle [rad] to a configuration.

    The bending plane contains z and the direction (cos plane_angle, sin plane_angle, 0) of
    dsbeam_base (default: the y-z plane, towards +y). The tip angle is measured from z towards
    that lateral direction.
    """
    pos = finite_array('planar position (lateral, z)', position, (2,))
    angle = float(finite_array('tip angle', tip_angle, ()))
    plane = float(finite_array('plane angle', plane_angle, ()))
    lateral = np.array([np.cos(plane), np.sin(plane), 0.0])
    target = pos[0] * lateral + np.array([0.0, 0.0, pos[1]])
    direction = np.sin(angle) * lateral + np.array([0.0, 0.0, np.cos(angle)])
    return solve_ik(geometry, target, direction, **kwargs)
