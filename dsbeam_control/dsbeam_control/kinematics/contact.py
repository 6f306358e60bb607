"""Contact of the backbone with rigid obstacles (any type of :mod:`.obstacles`).

One contact force per obstacle, at the backbone node that penetrates deepest, along the
obstacle's outward normal there. Inside the statics fixed point its magnitude is a scalar root
find on that penetration: a first step of ``gain`` [N/m] times the depth, then secant steps, and
never a pull (force >= 0). At convergence the penetration is zero and the force is the contact
reaction; ``gain`` sets the speed of convergence, not the answer. A wide contact patch is
represented by its deepest point (a point contact).
"""

import dataclasses

import numpy as np

from .loads import PointLoad, StaticsError

# A contact point has settled when a solve moved it by less than this arc [m] and turned its
# normal by less than this angle [rad]. Measured on the wrap scene: a warm-started stream of
# solves then lags the tightly settled point by up to 0.3 mm (0.7 % of the force, 25 um at the
# tip); 1e-4 m would not settle within the rounds where the point keeps sliding.
SETTLE_ARC, SETTLE_ANGLE = 1e-3, 1e-2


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


def solve_with_contact(solve, contact, tol=1e-7, max_solves=80, max_rounds=16, warm=None):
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

    Rounds (at most ``max_rounds``; a contact whose point slides over a strongly bent arm was
    measured to take 9 to settle, ``max_solves`` bounds the cost): with each contact's point
    (arc length) and normal held, every force magnitude f is
    the root of depth(f) = 0 (or f = 0 when the arm is clear), found by a secant kept inside a
    bracket [depth > 0, depth < 0] with bisection as the fallback; then the contact points and
    normals are taken again from the solved shape, until they stop moving.
    """
    state = _ContactSolve(solve, contact, tol, max_solves, warm)
    for _ in range(max_rounds):
        frozen = contact.deepest(state.result.s, state.result.positions)
        if all(d <= tol for d, _, _ in frozen) and not np.any(state.forces):
            return state.done()
        state.solve_forces(frozen)
        moved = contact.deepest(state.result.s, state.result.positions)
        # Settled: the contact point moved by less than SETTLE_ARC, its normal by less than
        # SETTLE_ANGLE, since it was frozen.
        settled = all(abs(a[1] - b[1]) < SETTLE_ARC and np.linalg.norm(a[2] - b[2]) < SETTLE_ANGLE
                      for a, b in zip(moved, frozen, strict=True))
        if settled and all(d <= tol for d, _, _ in moved):
            return state.done()
    raise StaticsError('contact did not settle in %d statics solves (penetration %.3g m)'
                       % (state.solves, contact.max_penetration(state.result.positions)))


class _ContactSolve:
    """The state of one contact solve: forces, secant slopes, solves spent, latest result."""

    def __init__(self, solve, contact, tol, max_solves, warm):
        self.solve, self.contact, self.tol, self.max_solves = solve, contact, tol, max_solves
        count = len(contact.obstacles)
        self.forces = np.zeros(count)
        self.slopes = [None] * count
        self.applied = None      # the (arc length, normal) points the forces of result act at
        self.before = ()
        if warm is not None and len(warm.contact_forces) == count:
            self.forces = np.array(warm.contact_forces, dtype=float)
            self.slopes = list(warm.contact_slopes)
            self.applied = [(s_c, np.asarray(n, dtype=float)) for s_c, n in warm.contact_points]
            self.before = tuple((s_c, n, f) for (s_c, n), f in zip(
                self.applied, self.forces, strict=True))
            if len(warm.contact_before) == count:
                # The racks move smoothly: extrapolate points and forces by their last change,
                # so that the first solve often meets the contacts already.
                self.applied, self.forces = _extrapolate(warm.contact_before, self.before)
            self.result = solve(_loads(self.applied, self.forces))
        else:
            self.result = solve([])
        self.solves = 1

    def done(self):
        """The latest result with the contact state filled in."""
        points = tuple((s_c, n) for _, s_c, n in self.contact.deepest(self.result.s,
                                                                      self.result.positions))
        return dataclasses.replace(self.result, contact_forces=tuple(self.forces.tolist()),
                                   contact_points=points, contact_slopes=tuple(self.slopes),
                                   contact_before=self.before)

    def solve_forces(self, frozen):
        """One round: with the contact points and normals held, find each force's root."""
        count = len(self.forces)
        low = np.zeros(count)
        high = np.full(count, np.inf)
        previous = [None] * count
        # Depths measured with the forces at slightly different points (a stream's start, see
        # _same_points) may step the force but must not enter the bracket or the slope.
        mixed = False
        if np.any(self.forces):
            if _same_points(self.applied, frozen):
                mixed = True
            else:
                # Re-apply the forces at the new points first, so that every depth of this
                # round belongs to this round's points and the bracket stays consistent.
                self.result = self.solve(_loads([(s_c, n) for _, s_c, n in frozen], self.forces))
                self.solves += 1
        self.applied = [(s_c, n) for _, s_c, n in frozen]
        while self.solves < self.max_solves:
            depths = _depths_at(self.contact, self.result, frozen)
            if all(abs(d) <= self.tol or (f == 0.0 and d <= 0)
                   for d, f in zip(depths, self.forces, strict=True)):
                return
            for i, depth in enumerate(depths):
                self._step_force(i, depth, low, high, previous, mixed)
            mixed = False
            self._solve_or_back_off(low, high)

    def _solve_or_back_off(self, low, high):
        """Solve at the current forces; a force the arm cannot carry bounds the bracket.

        A trial force past what the arm carries (the solve refuses: bent past its limit) is an
        upper end of the root's bracket: the forces that rose above their lower ends go back
        halfway and the solve is tried again (measured: 3 of 140 seeded cold contact cases
        were refused on such a first secant step, each solvable).
        """
        while True:
            try:
                self.result = self.solve(_loads(self.applied, self.forces))
                self.solves += 1
                return
            except StaticsError:
                self.solves += 1
                rose = self.forces > low
                if not rose.any() or self.solves >= self.max_solves:
                    raise
                high[rose] = np.minimum(high[rose], self.forces[rose])
                self.forces[rose] = (low[rose] + high[rose]) / 2

    def _step_force(self, i, depth, low, high, previous, mixed):
        """Secant on the latest slope (this stream's last one at first), else the gain."""
        f = self.forces[i]
        if mixed:
            pass
        elif depth > 0:
            low[i] = max(low[i], f)
        else:
            high[i] = min(high[i], f)
        if previous[i] is not None and previous[i][0] != f:
            slope = (depth - previous[i][1]) / (f - previous[i][0])
            if slope < 0:
                self.slopes[i] = slope
        new = (f - depth / self.slopes[i] if self.slopes[i] is not None
               else f + self.contact.gain * depth)
        if not low[i] <= new <= high[i]:
            new = (low[i] + high[i]) / 2 if np.isfinite(high[i]) else 2 * max(low[i], 1e-3)
        previous[i] = None if mixed else (f, depth)
        self.forces[i] = max(0.0, new)


def _extrapolate(older, newer):
    """Points and forces one step on from two contact states ((s, normal, force) each).

    A contact whose point jumped (by a millimetre of arc or more) is not extrapolated.
    """
    points, forces = [], []
    for (s0, n0, f0), (s1, n1, f1) in zip(older, newer, strict=True):
        if abs(s1 - s0) >= 1e-3 or f0 == 0.0:
            points.append((s1, n1))
            forces.append(f1)
            continue
        normal = 2 * np.asarray(n1) - np.asarray(n0)
        points.append((2 * s1 - s0, normal / np.linalg.norm(normal)))
        forces.append(max(0.0, 2 * f1 - f0) if f1 > 0 else 0.0)
    return points, np.array(forces)


def _loads(points, forces):
    """Point loads of the pressing contacts (force > 0) at (arc length, normal) points."""
    return [PointLoad(s_c, f * n) for (s_c, n), f in zip(points, forces, strict=True) if f > 0]


def _same_points(applied, frozen, arc=SETTLE_ARC, angle=SETTLE_ANGLE):
    """Whether the forces already act at the frozen points (within the settling tolerances).

    Then no solve is spent re-applying them.
    """
    return applied is not None and all(
        abs(a[0] - b[1]) < arc and np.linalg.norm(a[1] - b[2]) < angle
        for a, b in zip(applied, frozen, strict=True))


def _depths_at(contact, result, frozen):
    """Signed depth of each frozen contact point (arc length, normal) in the current shape."""
    return [obstacle.depth_along(result.sample([s_c])[0], normal, contact.arm_radius)
            for obstacle, (_, s_c, normal) in zip(contact.obstacles, frozen, strict=True)]
