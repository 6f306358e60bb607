"""Inverse kinematics: a tip target (position plus pointing direction) to a configuration.

Five degrees of freedom, five unknowns (L, a, b). Damped least squares (Levenberg-Marquardt) on
the residual [p(x) - p*, (t(x) - d*) * L_ref] with the tier's analytic tip Jacobian. Starts:
the seed when it is close (a warm start), else the nearest poses of a table of configurations
over the whole workspace (:class:`StartTable`: a cold start needs no seed), then a
constant-curvature arc through the target and a coarse grid. A step that would cross a limit is
solved with that limit held (:func:`_limited_step`), in the coordinates (L, u(0), u(L)) where
the bend limit is a disk at each end, and every trial point is projected onto the limits (L
clipped to its range, each end's curvature into its disk). A target the arm cannot reach ends
with ``converged = False`` and the closest pose found.
"""

import dataclasses
import functools
import math

import numpy as np
from scipy.spatial import cKDTree

from .configuration import (
    as_config_vector,
    boundary_configurations,
    configuration_problem,
    limit_clearance,
    uniform_configurations,
)
from .tiers import DEFAULT_TIER, make_tier
from .validation import KinematicsError, finite_array

_DIRECTION_LENGTH = 0.1  # [m]: weight of the direction residual against the position residual
# Configurations in the table of cold starts: about seven per axis of the five-dimensional
# configuration space. Measured over 400 cold exact_3d targets (inside the limits and on them):
# 4,096 leave 2 unsolved and 13.5 iterations on average, 16,384 none and 9.1, 65,536 none and
# 7.3 but take 0.55 s to build against 0.07 s. Built once per geometry and tier.
START_TABLE_SIZE = 16384
BOUNDARY_SHARE = 0.25   # of the table on the limits: solutions there are hard to reach from inside
# Cold starts: the nearest tabled poses are tried first, each for at most QUICK_ITERATIONS
# (from a start in the basin the solver converges in 3 to 6; measured over 200 random targets:
# the nearest start converges in 9 of 10, one of the next five in most of the rest).
TABLED_STARTS = 6
QUICK_ITERATIONS = 12
RESTARTS = 3          # fresh-damping restarts of a full try that ran out of iterations
CLOSE_SEED = 1e-3     # [m] of residual: a seed this close goes first without asking the table
STARTS_POOL = 32      # the tabled starts are picked among this many nearest poses ...
STARTS_SPREAD = 0.25  # ... each this far from the others (StartTable.nearest)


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


class StartTable:
    """Tip poses of a fixed, seeded set of configurations: the cold starts of :func:`solve_ik`.

    :func:`uniform_configurations` inside the arm's limits and a quarter of
    :func:`boundary_configurations` on them (plus the straight arm at both length limits),
    each with the tip pose of the tier (of its ``coarse`` model when it has one) as the point
    ``[p, t * 0.1 m]`` of the IK's residual space, in a k-d tree. The nearest tabled point to
    a target is a start in the basin of its solution for targets anywhere in the workspace,
    where the constant-curvature arc of :func:`arc_guess` misses S-shaped and strongly bent
    solutions. Use :func:`start_table` for the shared table of a geometry and tier.
    """

    def __init__(self, geometry, tier, size=None, seed=0):
        size = START_TABLE_SIZE if size is None else size
        rng = np.random.default_rng(seed)
        straight = [[geometry.length_min, 0, 0, 0, 0], [geometry.length_max, 0, 0, 0, 0]]
        boundary = int(size * BOUNDARY_SHARE)
        self.configurations = np.concatenate(
            [straight, uniform_configurations(geometry, rng, size - boundary),
             boundary_configurations(geometry, rng, boundary)])
        xs = self.configurations
        self._scaled = np.column_stack([
            (xs[:, 0] - geometry.length_min) / (geometry.length_max - geometry.length_min),
            xs[:, 1:3] / geometry.max_curvature,
            (xs[:, 1:3] + xs[:, 3:5] * xs[:, :1]) / geometry.max_curvature])
        positions, rotations = (tier.coarse or tier).tip_poses(geometry, xs)
        self._tree = cKDTree(np.hstack([positions, rotations[:, :, 2] * _DIRECTION_LENGTH]))

    def nearest(self, position, direction, count=1, pool=1, spread=0.0):
        """Up to ``count`` tabled configurations with tips near the target, nearest first.

        Near the edge of the workspace the nearest tabled poses often all lie on a fold of it
        whose configurations end in one local minimum, while the solution's neighbours are
        only a little further away. So the starts are picked among the ``pool`` nearest:
        each next one the nearest whose configuration lies at least ``spread`` (a distance
        in (L, u(0), u(L)) scaled by the arm's range of each) from every one picked before.

        Returns
        -------
        configurations : ndarray, shape (k, 5), k <= count
            Copies.
        distances : ndarray, shape (k,)
            Norms of the IK residual [p - p*, (t - d*) * 0.1 m] at each [m].
        """
        point = np.concatenate([position, direction * _DIRECTION_LENGTH])
        distances, indices = self._tree.query(point, k=[k + 1 for k in range(max(pool, count))])
        # Past the last finite distance there are no neighbours (a target of ~1e154 m).
        found = int(np.count_nonzero(np.isfinite(distances)))   # sorted: the finite ones first
        indices, distances = indices[:found], distances[:found]
        scaled = self._scaled[indices]
        ranks = []
        free = np.ones(found, dtype=bool)   # at least spread away from every one picked
        while len(ranks) < count and free.any():
            rank = int(np.argmax(free))     # the nearest free one
            ranks.append(rank)
            free &= ((scaled - scaled[rank]) ** 2).sum(axis=1) >= spread * spread
            free[rank] = False              # (a spread of 0 would free it again)
        return self.configurations[indices[ranks]], distances[ranks]


@functools.lru_cache(maxsize=16)
def start_table(geometry, tier):
    """The :class:`StartTable` of ``geometry`` and ``tier`` (a Tier), built once and shared."""
    return StartTable(geometry, tier)


def inward_starts(geometry, x):
    """Starts a little inside the limits from ``x``, when ``x`` lies on one; else none.

    The bend limit has local minima of the residual (within micrometres of the target where
    the arm is close to a fold of its workspace) that a solver on it cannot leave, though the
    solution lies just inside. Measured on the three such cases found among 600 random
    targets: from the stuck end with u scaled by 0.95, 0.9 or 0.8 (one of them in each case)
    the solver reached the solution in 5 or 6 iterations.
    """
    if limit_clearance(geometry, x)[1] > geometry.bend_limit * 1e-6:
        return []
    return [np.concatenate([x[:1], x[1:] * k]) for k in (0.95, 0.9, 0.8)]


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
    best = None
    tries = []     # (result, iteration cap) of each try so far: the starts read them
    total_iterations = 0
    for start, iterations in _starts(geometry, model, target_p, target_d, seed, max_iterations,
                                     tries):
        result = _levenberg_marquardt(geometry, model, start, target_p, target_d, position_tol,
                                      direction_tol, iterations)
        total_iterations += result.iterations
        tries.append((result, iterations))
        if best is None or _cost(result) < _cost(best):
            best = result
        if result.converged:
            break
    return dataclasses.replace(best, iterations=total_iterations)


def resumed_starts(tries, x, max_iterations):
    """A full try from ``x``; again from where it stopped, while its iterations ran out.

    On an ill-conditioned target (condition numbers of 1e5 near a loop) the damping grows as
    the solver crawls along a valley; from the same point with the damping reset it converges
    in a few iterations (measured). ``tries`` is the solver's list of (result, cap), appended
    as the tries run; up to RESTARTS restarts.
    """
    yield x, max_iterations
    for _ in range(RESTARTS):
        last, cap = tries[-1]
        if last.converged or last.iterations < cap:
            return
        yield last.x, max_iterations


def _starts(geometry, model, target_p, target_d, seed, max_iterations, tries):
    """The starts of :func:`solve_ik`, lazily: (configuration (5,), iteration cap) pairs.

    ``tries`` is the solver's list of (result, cap) so far: later starts depend on them.
    """
    # First quick tries, each cut short after QUICK_ITERATIONS: the seed when it is at
    # least as close to the target as the nearest tabled pose (a warm start, and the
    # solution nearest the current arm), then the nearest tabled starts. Then full tries,
    # lazily (the fallback grid costs time only when everything before it failed), the
    # first from the best quick try's end: near folds of the workspace (Jacobian condition
    # numbers of 1e6) a try can crawl in a flat valley with its damping grown, and the
    # same point converges in a few iterations with the damping reset (measured).
    quick = min(QUICK_ITERATIONS, max_iterations)
    warm = None if seed is None else _project(geometry, as_config_vector(seed))
    near = np.inf if warm is None else _residual_norm(model, geometry, warm, target_p,
                                                      target_d)
    if near <= CLOSE_SEED:
        yield warm, quick   # a warm start: the table is not even asked
    tabled, distances = start_table(geometry, model).nearest(
        target_p, target_d, TABLED_STARTS, STARTS_POOL, STARTS_SPREAD)
    if warm is not None and CLOSE_SEED < near <= (distances[0] if len(distances)
                                                   else np.inf):
        yield warm, quick
    for start in tabled:
        yield start, quick
    ends = sorted((r for r, cap in tries if cap < max_iterations), key=_cost)
    if ends:    # the quick tries' ends, the closest first
        yield from resumed_starts(tries, ends[0].x, max_iterations)
        for start in inward_starts(geometry, ends[0].x):
            yield start, quick
    # The other quick tries go on next: near a loop of the arm (its tip back at the base)
    # most starts lead into one local minimum a millimetre off, which the closest quick
    # try may be heading for, while a start further off reaches the solution.
    for result in ends[1:]:
        yield from resumed_starts(tries, result.x, max_iterations)
    if warm is not None:
        yield warm, max_iterations
    yield arc_guess(geometry, target_p), max_iterations
    for start in fallback_starts(geometry, target_p):
        yield start, max_iterations


def _residual_norm(model, geometry, x, target_p, target_d):
    # On the coarse model where there is one: it only decides which start goes first.
    position, rotation = (model.coarse or model).tip_pose(geometry, x)
    return math.hypot(*(position - target_p),
                      *((rotation[:, 2] - target_d) * _DIRECTION_LENGTH))


def _cost(result):
    return result.position_error ** 2 + (result.direction_error * _DIRECTION_LENGTH) ** 2


_EYE5 = np.eye(5)
_EYE5.setflags(write=False)


def _ends(x):
    """(L, u(0), u(L)) of x = (L, a, b), (5,): the coordinates the solver steps in.

    In them the bend limit is two separate disks (|u(0)|, |u(L)| <= max_curvature) instead of
    one coupled bound, and a change of L leaves the curvature at the tip as it is: measured
    over 4,000 cold targets, 5 left unsolved against 6 (exact_3d) and none against 1
    (planar), with fewer iterations (9.3 against 9.6 on average).
    """
    length, ax, ay, bx, by = x.tolist()
    return np.array([length, ax, ay, ax + bx * length, ay + by * length])


def _from_ends(y):
    """(L, a, b) of y = (L, u(0), u(L)), (5,)."""
    length, ax, ay, cx, cy = y.tolist()
    return np.array([length, ax, ay, (cx - ax) / length, (cy - ay) / length])


def _ends_jacobian(y):
    """Jacobian dx/dy (5, 5) of x = _from_ends(y)."""
    length, ax, ay, cx, cy = y.tolist()
    inv = 1.0 / length
    return np.array([[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, 0],
                     [-(cx - ax) * inv * inv, -inv, 0, inv, 0],
                     [-(cy - ay) * inv * inv, 0, -inv, 0, inv]])


def _project_ends(geometry, y):
    """Clip L into its range and each end's curvature into the bend limit's disk."""
    length, ax, ay, cx, cy = y.tolist()
    length = min(max(length, geometry.length_min), geometry.length_max)
    edge = geometry.max_curvature * (1 - 1e-9)
    base, tip = math.hypot(ax, ay), math.hypot(cx, cy)
    sa = edge / base if base > edge else 1.0
    sc = edge / tip if tip > edge else 1.0
    return np.array([length, ax * sa, ay * sa, cx * sc, cy * sc])


def _crossed_limits(geometry, y, step):
    """The limits y + step crosses, linearised at y: rows (k, 5) and targets (k,)."""
    length, ax, ay, cx, cy = y.tolist()
    sl, sax, say, scx, scy = step.tolist()
    rows, targets = [], []
    if length + sl > geometry.length_max or length + sl < geometry.length_min:
        end = geometry.length_max if length + sl > geometry.length_max else geometry.length_min
        rows.append((1.0, 0.0, 0.0, 0.0, 0.0))
        targets.append(end - length)
    edge = geometry.max_curvature * (1 - 1e-9)
    if math.hypot(ax + sax, ay + say) > edge:
        rows.append((0.0, ax, ay, 0.0, 0.0))
        targets.append(0.5 * (edge * edge - ax * ax - ay * ay))
    if math.hypot(cx + scx, cy + scy) > edge:
        rows.append((0.0, 0.0, 0.0, cx, cy))
        targets.append(0.5 * (edge * edge - cx * cx - cy * cy))
    return rows, targets


def _limited_step(geometry, y, hessian, gradient):
    """Step of the damped normal equations, put onto the limits it would cross.

    Clipping or scaling an outward step back afterwards breaks the step's balance between
    the unknowns: near a solution on a limit (the arm at full length, or bent as far as it
    goes) every trial point then costs more than the last and the solver crawls, measured
    at over 800 iterations. Solving with the crossed limits as equality constraints (the KKT
    system) lets the other unknowns take up what the limit holds back.
    """
    step = np.linalg.solve(hessian, -gradient)
    rows, targets = _crossed_limits(geometry, y, step)
    if not rows:
        return step
    k = len(rows)
    kkt = np.zeros((5 + k, 5 + k))
    kkt[:5, :5] = hessian
    kkt[:5, 5:] = np.transpose(rows)
    kkt[5:, :5] = rows
    try:
        return np.linalg.solve(kkt, np.concatenate([-gradient, targets]))[:5]
    except np.linalg.LinAlgError:
        return step   # dependent limits: the projection alone


def _levenberg_marquardt(geometry, model, x, target_p, target_d, position_tol, direction_tol,
                         max_iterations):
    def evaluate(yy):
        # Pose and Jacobian together: an accepted trial point needs its Jacobian next.
        p, rot, jt = model.tip_pose_and_jacobian_kernel(geometry, _from_ends(yy))
        res = np.concatenate([p - target_p, (rot[:, 2] - target_d) * _DIRECTION_LENGTH])
        jac = np.vstack([jt[:3], _tangent_rows(jt[3:], rot[:, 2]) * _DIRECTION_LENGTH])
        return p, rot, res, jac @ _ends_jacobian(yy)

    x = _project_ends(geometry, _ends(x))   # from here on x holds (L, u(0), u(L))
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
        growth = 2.0
        while damping < 1e12:
            step = _limited_step(geometry, x, jtj + damping * (np.diag(np.diag(jtj))
                                                               + 1e-12 * _EYE5), grad)
            x_new = _project_ends(geometry, x + step)
            p_new, rot_new, res_new, jac_new = evaluate(x_new)
            cost_new = res_new @ res_new
            if cost_new < cost:
                # Nielsen's update by the gain ratio (actual over predicted decrease): the
                # damping falls fast where the linear model is good and stays where it is not.
                predicted = cost - float(np.sum((res + jac @ (x_new - x)) ** 2))
                gain = (cost - cost_new) / predicted if predicted > 0 else 1.0
                damping = max(damping * max(1 / 3, 1 - (2 * min(gain, 1.0) - 1) ** 3), 1e-12)
                improved = True
                break
            damping *= growth
            growth *= 2
        if not improved:
            break  # no descent left: a local minimum of the (projected) problem
        moved = np.max(np.abs(x_new - x))
        x, p, rot, res, jac, cost = x_new, p_new, rot_new, res_new, jac_new, cost_new
        if moved < 1e-15:
            break
    x = _from_ends(x)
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
