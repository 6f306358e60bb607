"""Contact of the backbone with rigid obstacles: sphere, infinite cylinder, half-space.

One contact force per obstacle, at the backbone node that penetrates deepest, along the
obstacle's outward normal there. Inside the statics fixed point its magnitude is a scalar root
find on that penetration: a first step of ``gain`` [N/m] times the depth, then secant steps, and
never a pull (force >= 0). At convergence the penetration is zero and the force is the contact
reaction; ``gain`` sets the speed of convergence, not the answer. A wide contact patch is
represented by its deepest point (a point contact).
"""

import dataclasses

import numpy as np

from .statics import PointLoad


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A rigid obstacle: ``kind`` sphere, cylinder or plane, with its parameters (dsbeam_base)."""

    kind: str
    point: np.ndarray
    vector: np.ndarray       # cylinder axis or plane normal (unit); zero for a sphere
    radius: float            # zero for a plane

    def penetration(self, points, arm_radius):
        """Depth (N,) [m] (positive inside) and outward unit normals (N, 3) at ``points``."""
        rel = points - self.point
        if self.kind == 'plane':
            depth = arm_radius - rel @ self.vector
            return depth, np.broadcast_to(self.vector, points.shape)
        if self.kind == 'cylinder':
            rel = rel - np.outer(rel @ self.vector, self.vector)
        dist = np.linalg.norm(rel, axis=1)
        normal = rel / np.maximum(dist, 1e-12)[:, None]
        return self.radius + arm_radius - dist, normal




class PointContact:
    """Point contacts of the backbone (a tube of ``arm_radius``) with ``obstacles``."""

    def __init__(self, obstacles, gain, arm_radius):
        self.obstacles = tuple(obstacles)
        self.gain = float(gain)
        self.arm_radius = float(arm_radius)

    def deepest(self, s, positions):
        """Per obstacle: (depth [m], arc length [m], outward normal (3,)) of the deepest node."""
        out = []
        for obstacle in self.obstacles:
            depth, normal = obstacle.penetration(positions, self.arm_radius)
            k = int(np.argmax(depth))
            if 0 < k < len(s) - 1:
                # Refine between the nodes (parabola through three depths) so that the contact
                # point moves continuously with the shape instead of jumping node to node.
                d0, d1, d2 = depth[k - 1], depth[k], depth[k + 1]
                curvature = d0 - 2 * d1 + d2
                offset = 0.5 * (d0 - d2) / curvature if curvature < 0 else 0.0
                offset = float(np.clip(offset, -1.0, 1.0))
                j = k + 1 if offset > 0 else k - 1
                s_star = s[k] + abs(offset) * (s[j] - s[k])
                point = positions[k] + abs(offset) * (positions[j] - positions[k])
                d_star, n_star = obstacle.penetration(point[None, :], self.arm_radius)
                out.append((float(d_star[0]), float(s_star), np.array(n_star[0])))
            else:
                out.append((float(depth[k]), float(s[k]), np.array(normal[k])))
        return out

    def max_penetration(self, positions):
        """Deepest penetration of any node into any obstacle [m] (0 when clear)."""
        depth = [np.max(o.penetration(positions, self.arm_radius)[0]) for o in self.obstacles]
        return max(0.0, *depth) if depth else 0.0


def solve_with_contact(solve, contact, tol=1e-7, max_solves=80, max_rounds=8, warm=None):
    """Solve statics with point contacts.

    Parameters
    ----------
    solve : callable(extra_loads) -> StaticsResult
        The statics without contact, given extra point loads.
    contact : PointContact
    tol : float
        Allowed penetration (and gap while pressing) at convergence [m].
    warm : StaticsResult, optional
        A previous solution with the same obstacles (a stream): its contact forces, points and
        secant slopes are the start, so a small change of the racks takes two or three solves.

    Returns
    -------
    StaticsResult
        With ``contact_forces``, ``contact_points`` and ``contact_slopes`` filled in.

    Rounds: with each contact's point (arc length) and normal held, every force magnitude f is
    the root of depth(f) = 0 (or f = 0 when the arm is clear), found by a secant kept inside a
    bracket [depth > 0, depth < 0] with bisection as the fallback; then the contact points and
    normals are taken again from the solved shape, until they stop moving.
    """
    from .statics import StaticsError
    count = len(contact.obstacles)
    forces = np.zeros(count)
    slopes = [None] * count
    applied = None           # the (arc length, normal) points the forces of ``result`` act at
    if warm is not None and len(warm.contact_forces) == count:
        forces = np.array(warm.contact_forces, dtype=float)
        slopes = list(warm.contact_slopes)
        applied = [(s_c, np.asarray(n, dtype=float)) for s_c, n in warm.contact_points]
        result = solve(_loads(applied, forces))
    else:
        result = solve([])
    solves = 1

    def done(result):
        points = tuple((s_c, n) for _, s_c, n in contact.deepest(result.s, result.positions))
        return dataclasses.replace(result, contact_forces=tuple(forces.tolist()),
                                   contact_points=points, contact_slopes=tuple(slopes))
    for _ in range(max_rounds):
        frozen = contact.deepest(result.s, result.positions)
        if all(d <= tol for d, _, _ in frozen) and not np.any(forces):
            return done(result)
        low = np.zeros(count)
        high = np.full(count, np.inf)
        previous = [None] * count
        if np.any(forces) and not _same_points(applied, frozen):
            # Re-apply the forces at the new points first, so that every depth of this round
            # belongs to this round's points and the bracket stays consistent.
            result = solve(_loads([(s_c, n) for _, s_c, n in frozen], forces))
            solves += 1
        applied = [(s_c, n) for _, s_c, n in frozen]
        while solves < max_solves:
            depths = _depths_at(contact, result, frozen)
            if all(abs(d) <= tol or (f == 0.0 and d <= 0)
                   for d, f in zip(depths, forces, strict=True)):
                break
            for i, depth in enumerate(depths):
                f = forces[i]
                if depth > 0:
                    low[i] = max(low[i], f)
                else:
                    high[i] = min(high[i], f)
                if previous[i] is not None and previous[i][0] != f:
                    slope = (depth - previous[i][1]) / (f - previous[i][0])
                    if slope < 0:
                        slopes[i] = slope
                # Secant on the latest slope (this stream's last one at first), else the gain.
                new = f - depth / slopes[i] if slopes[i] is not None else f + contact.gain * depth
                if not low[i] <= new <= high[i]:
                    new = ((low[i] + high[i]) / 2 if np.isfinite(high[i])
                           else 2 * max(low[i], 1e-3))
                previous[i] = (f, depth)
                forces[i] = max(0.0, new)
            result = solve(_loads(applied, forces))
            solves += 1
        moved = contact.deepest(result.s, result.positions)
        # Settled: the contact point moved by less than a millimetre of arc, its normal by
        # less than 10 mrad, since it was frozen.
        settled = all(abs(a[1] - b[1]) < 1e-3 and np.linalg.norm(a[2] - b[2]) < 1e-2
                      for a, b in zip(moved, frozen, strict=True))
        if settled and all(d <= tol for d, _, _ in moved):
            return done(result)
    raise StaticsError('contact did not settle in %d statics solves (penetration %.3g m)'
                       % (solves, contact.max_penetration(result.positions)))


def _loads(points, forces):
    """Point loads of the pressing contacts (force > 0) at (arc length, normal) points."""
    return [PointLoad(s_c, f * n) for (s_c, n), f in zip(points, forces, strict=True) if f > 0]


def _same_points(applied, frozen, arc=1e-3, angle=1e-2):
    """Whether the forces already act at the frozen points (within the settling tolerances).

    Then no solve is spent re-applying them.
    """
    return applied is not None and all(
        abs(a[0] - b[1]) < arc and np.linalg.norm(a[1] - b[2]) < angle
        for a, b in zip(applied, frozen, strict=True))


def _depths_at(contact, result, frozen):
    """Signed depth of each frozen contact point (arc length, normal) in the current shape."""
    out = []
    for obstacle, (_, s_c, normal) in zip(contact.obstacles, frozen, strict=True):
        point = result.sample([s_c])[0]
        rel = point - obstacle.point
        if obstacle.kind == 'plane':
            out.append(float(contact.arm_radius - rel @ normal))
            continue
        if obstacle.kind == 'cylinder':
            rel = rel - (rel @ obstacle.vector) * obstacle.vector
        out.append(float(obstacle.radius + contact.arm_radius - rel @ normal))
    return out
