"""What the planar and the 3D disk-resolved statics share.

The rods' lengths and tensions of the unloaded shape, and the solver: Newton on the
Lagrangian's stationarity, load steps, the clearance continuation, a bent few-disk shape
reached from straight.

A model derived from :class:`DiskSolver` provides its unknowns (``size``, ``geometric``,
``i_t``), ``initial_guess()``, ``_assemble(x, held, points, springs)`` -> (gradient, sparse
Hessian), ``_step_scales()``, ``_clip_holes(x, step)``, ``_check(x)``, ``_load_force(load)``
and ``_result(x, iterations, loads)``.
"""

import dataclasses
import functools
import math

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .disk_terms import pinned_bay_factor
from .loads import StaticsError, parse_loads
from .validation import KinematicsError, finite_array

RIGID_FACTOR = 1e6          # ``rigid`` racks: EA times this (the tension stays determinate)
CONTACT_FACTOR = 1e3        # hole wall stiffness, in units of one bay's 12 EI / p^3
FREE_PLAY_FACTOR = 1e-5     # centring spring inside the clearance, in one bay's 12 EI / p^3
# Newton has stalled when, once a step has come within its limit (the basin), its scaled step
# has not shrunk to 0.7 of its smallest yet for this many iterations: it cycles (the hole
# walls' contact pattern flipping back and forth), and the continuation's smaller step is the
# way on, not the rest of max_iterations. (Before the basin, a long walk of limited steps, the
# elastica under a large load, is progress however erratic its steps.)
STALL_ITERATIONS = 10


def _scaled(points, t):
    """Load points with their forces times t."""
    return [(station, lever, force * t) for station, lever, force in points]


class UnknownCounter:
    """Hands out consecutive indices of the unknowns, block by block."""

    def __init__(self):
        self.count = 0

    def take(self, shape):
        """The next ``prod(shape)`` indices, in that shape."""
        size = int(np.prod(shape))
        out = np.arange(self.count, self.count + size).reshape(shape)
        self.count += size
        return out


class SparseSystem:
    """Gradient and sparse Hessian gathered from terms given in local unknowns (-1: fixed)."""

    def __init__(self, size):
        self.size = size
        self.grad = np.zeros(size + 1)          # the last entry takes the fixed unknowns
        self.rows, self.cols, self.vals = [], [], []

    def add(self, index, grad, hess):
        """Add terms: index (n, l) global unknowns, grad (n, l), hess (n, l, l)."""
        np.add.at(self.grad, index.ravel(), grad.ravel())
        rr = np.broadcast_to(index[:, :, None], hess.shape)
        cc = np.broadcast_to(index[:, None, :], hess.shape)
        keep = (rr >= 0) & (cc >= 0)
        self.rows.append(rr[keep])
        self.cols.append(cc[keep])
        self.vals.append(hess[keep])

    def result(self):
        """(gradient (size,), Hessian (size, size) CSC)."""
        rows, cols, vals = (np.concatenate(a) for a in (self.rows, self.cols, self.vals))
        matrix = scipy.sparse.csc_matrix((vals, (rows, cols)), shape=(self.size, self.size))
        return self.grad[:self.size], matrix


class DiskSolver:
    """The shared part of :class:`.disk_statics.PlanarDiskModel` and the 3D model."""

    def __init__(self, design, held_lengths):
        self.design = design
        self.s = design.stations
        self.k = len(self.s) - 1
        self.h = np.diff(self.s)
        self.held = np.array([r.held for r in design.rods])
        self.r = len(design.rods)
        self.m = design.bay_elements
        self.ei = design.rod_ei
        stiff = self.ei * 12 / design.disk_pitch ** 3
        self.contact_stiffness = CONTACT_FACTOR * stiff
        self.free_play_stiffness = FREE_PLAY_FACTOR * stiff
        self.gap = design.hole_clearance / 2
        self._held = None
        self._held_given = held_lengths is not None
        self._factor = None     # (unknowns, loads, springs, LU) of the last converged solve
        if held_lengths is not None:
            held = finite_array('held_lengths', held_lengths, (self.r,))
            if np.any(held <= 0):
                raise KinematicsError('held_lengths must be positive [m], got %s' % held)
            self._held = held

    # ------------------------------------------------------------------ the unloaded shape
    @functools.cached_property
    def _rest_lengths(self):
        """The rods' lengths along the unloaded continuous shape (model.md section 4).

        A rod at body offset d(s) runs along R (d'_x, d'_y, 1 + u_x d_y - u_y d_x), u = a + b s.
        """
        nodes, weights = np.polynomial.legendre.leggauss(64)
        length = self.design.length
        s = (nodes + 1) * length / 2
        a, b = np.asarray(self.design.a), np.asarray(self.design.b)
        ux, uy = a[0] + b[0] * s, a[1] + b[1] * s
        off = self.design.offsets(s)
        w = 1 + ux[None] * off[:, :, 1] - uy[None] * off[:, :, 0]
        slopes = self.design.slopes()
        return (np.sqrt(w ** 2 + np.sum(slopes ** 2, 1)[:, None]) @ weights) * (length / 2)

    def _compliance(self):
        """1 / k_j of every rod [m/N] (zero for free rods: they are not in the system)."""
        ea = self.design.rod_ea * (RIGID_FACTOR if self.design.racks == 'rigid' else 1.0)
        return np.where(self.held, self._rest_lengths / ea, 0.0)

    def unloaded_tensions(self):
        """Rod tensions [N] that hold the unloaded shape in the continuous model.

        EI u(s) = sum_j T_j (-d_jy(s), d_jx(s)) and no axial load, the smallest such set (held
        rods only), as :func:`.statics.tension_map` for the racks.
        """
        held = np.flatnonzero(self.held)
        a, b = np.asarray(self.design.a), np.asarray(self.design.b)
        if not held.size:
            if np.any(a) or np.any(b):
                raise KinematicsError('a bent unloaded shape needs held rods: every rod is free')
            return np.zeros(self.r)
        ei = self.design.total_ei + self.design.joint_bending_stiffness * self.design.disk_pitch
        off0 = self.design.offsets([0.0])[:, 0]
        slopes = self.design.slopes()
        stretch = np.sqrt(1 + np.sum(slopes ** 2, 1))
        rows = np.vstack([off0[held, 1], slopes[held, 1], off0[held, 0], slopes[held, 0],
                          1 / stretch[held]])
        rhs = np.array([-ei * a[0], -ei * b[0], ei * a[1], ei * b[1], 0.0])
        out = np.zeros(self.r)
        out[held] = np.linalg.lstsq(rows, rhs, rcond=None)[0]
        return out

    def held_lengths(self):
        """Unstretched held lengths l0 (R,) [m]: those given, or the default.

        The default: the unloaded shape's rod lengths less the stretch of the tensions that
        hold it (the racks held as the elastic tier holds them). Free rods' entries are unused.
        """
        if self._held is None:
            self._held = self._rest_lengths - self._compliance() * self.unloaded_tensions()
        return self._held

    # ---------------------------------------------------------------------- shared checks
    def _refuse_folds(self, turn):
        """Refuse joint turns (K,) [rad] at which neighbouring disks would pass each other.

        Two disks of radius r (the farthest hole and its rod) a segment h apart touch at their
        rims once the joint between them turns 2 atan(h / 2r).
        """
        offsets = self.design.offsets(self.s)
        radius = np.max(np.hypot(offsets[:, :, 0], offsets[:, :, 1]), axis=0)
        radius = np.maximum(radius, 1e-9) + self.design.rod_diameter / 2
        limit = np.minimum(2 * np.arctan(self.h / (radius[:-1] + radius[1:])), np.pi / 2)
        worst = int(np.argmax(turn / limit))
        if turn[worst] >= limit[worst]:
            raise StaticsError('the solution folds the arm: the joint at s = %.4g m turns %.3g '
                               'rad, past %.3g rad where its disks touch; reduce the load'
                               % (self.s[worst] + self.h[worst] / 2, turn[worst], limit[worst]))

    def _check_points(self, s_values):
        """Arc lengths (n,) for the compliance, checked to lie on the arm."""
        s_values = np.atleast_1d(np.asarray(s_values, dtype=float))
        if np.any(s_values < 0) or np.any(s_values > self.design.length * (1 + 1e-12)):
            raise KinematicsError('compliance points must lie in [0, L = %g] m, got %s'
                                  % (self.design.length, s_values))
        return s_values

    def _buckling_factors(self, chord, tensions):
        """P_cr / compression (R, K) of bays of chords (R, K) [m] pinned in their holes.

        P_cr = f_m EI / c^2 with the solve's own elements (f_m -> pi^2); inf in tension.
        """
        critical = pinned_bay_factor(self.m) * self.ei / chord ** 2
        compression = -tensions[:, None]
        # A compression below 1e-9 of the bay's critical load is the solver's rounding.
        return np.where(compression > 1e-9 * critical,
                        critical / np.maximum(compression, 1e-300), np.inf)

    # ------------------------------------------------------------------------------ loads
    def _station_lever(self, s):
        """(station, lever) of arc length s: the nearer station's rigid body carries the point.

        Each segment turns at its middle, so a point on its first half moves with the station
        before it and one on its second half with the station after it; lever is s - s_station.
        """
        k = int(np.clip(np.searchsorted(self.s, s, side='right') - 1, 0, self.k - 1))
        if s <= self.s[k] + self.h[k] / 2:
            return k, s - self.s[k]
        return k + 1, -(self.s[k + 1] - s)

    def _load_points(self, loads):
        """(station, lever, force) of each point load; the guide's segment carries none."""
        out = []
        for load in loads:
            force = self._load_force(load)
            station, lever = self._station_lever(load.s)
            if station != 0:          # rigid with the clamped guide: it moves nothing
                out.append((station, lever, force))
        return out

    def system(self, unknowns, loads=(), stage=1.0):
        """The Lagrangian's gradient (size,) and Hessian (sparse, size x size) at ``unknowns``.

        ``stage`` in [0, 1]: where in the clearance continuation (1: the final hole walls).
        What Newton's method and the tangent quantities use; public for checks of the model.
        """
        points = self._load_points(parse_loads(loads, self.design.length))
        return self._assemble(np.asarray(unknowns, dtype=float), self.held_lengths(), points,
                              self._springs(stage))

    # ------------------------------------------------------------------------------ solve
    def solve(self, loads=(), initial=None, max_iterations=60):
        """The equilibrium under point loads (dsbeam_base) [N].

        Parameters
        ----------
        loads : sequence of PointLoad or {"s": s, "force": [fx, fy, fz]}
        initial : equilibrium, optional
            A solution of this model to start from.

        Raises
        ------
        StaticsError
            When Newton's method does not converge even in load steps, or the solution folds.
        """
        loads = parse_loads(loads, self.design.length)
        points = self._load_points(loads)
        held = self.held_lengths()
        x = initial.unknowns.copy() if initial is not None else self.initial_guess()
        if initial is not None and self.gap > 0:
            # From a solution with the walls in place, the nearby equilibrium directly (a stream
            # of solves); the continuation below only when that fails.
            try:
                x_load, used = self._newton(x, held, points, self._springs(1.0), max_iterations)
                return self._result(x_load, used, loads)
            except StaticsError:
                pass
        springs = self._springs(0.0 if self.gap else 1.0)
        try:
            x_load, used = self._loaded(x, held, points, springs, max_iterations)
        except StaticsError:
            if initial is not None or self._held_given or not any(
                    self.design.a + self.design.b):
                raise
            # Few disks hold the continuous model's bent shape only far from it: reach it from
            # the straight arm, the held lengths moved there step by step.
            x_load, used = self._bent_from_straight(held, points, springs, max_iterations)
        if self.gap == 0:
            return self._result(x_load, used, loads)
        try:
            x_load, more = self._path(x_load, lambda t: (held, points, self._springs(t)),
                                      max_iterations, 'the rods could be brought to the walls '
                                      'of their holes only up to %.3g of the way (the '
                                      'clearance continuation)')
        except StaticsError:
            if not points:
                raise
            # Stiffening the walls under the full load failed: load and walls together, from
            # the unloaded arm in the soft stage.
            x_rest, more = self._newton(x, held, [], springs, max_iterations)
            x_load, again = self._path(
                x_rest, lambda t: (held, _scaled(points, t), self._springs(t)), max_iterations,
                'the load and the hole walls could be brought in only up to %.3g of the way '
                '(the clearance continuation)')
            more += again
        return self._result(x_load, used + more, loads)

    def _springs(self, t):
        """(wall, centring) stiffness at the clearance continuation's parameter t in [0, 1].

        t = 0: walls 1e-3 and a centring spring 1e4 times their final values (a well-posed
        start); t = 1: the final values.
        """
        return (self.contact_stiffness * 1e-3 ** (1 - t),
                self.free_play_stiffness * 1e4 ** (1 - t))

    def _path(self, x, problem, max_iterations, failure):
        """Follow ``problem(t)`` -> (held, points, springs) from t = 0 (solved at x) to 1.

        The step in t halves where Newton fails and doubles after a success; below 1e-3 the
        path is refused with ``failure % t``.
        """
        used, t, step = 0, 0.0, 0.25
        while t < 1.0:
            trial = min(1.0, t + step)
            try:
                x_new, n = self._newton(x, *problem(trial), max_iterations)
            except StaticsError:
                step /= 2
                if step < 1e-3:
                    raise StaticsError('the disk statics did not converge: ' + failure % t
                                       ) from None
                continue
            x, t, used = x_new, trial, used + n
            step = min(step * 2, 1.0)
        return x, used

    def _loaded(self, x, held, points, springs, max_iterations):
        """Newton at the full load; on failure, the load in growing fractions from x."""
        try:
            return self._newton(x, held, points, springs, max_iterations)
        except StaticsError:
            if not points:
                raise
        return self._path(x, lambda t: (held, _scaled(points, t), springs), max_iterations,
                          'the load could be applied only up to %.3g of its value (a buckling '
                          'or folding load?)')

    def _bent_from_straight(self, held, points, springs, max_iterations):
        """Continue from the straight arm's held lengths to ``held``, then apply the loads."""
        straight = type(self)(dataclasses.replace(self.design, a=(0.0, 0.0), b=(0.0, 0.0)))
        start = straight.held_lengths()
        x, used = self._path(straight.initial_guess(),
                             lambda t: (start + t * (held - start), [], springs),
                             max_iterations, 'no equilibrium of this design holds the bent '
                             'shape beyond %.3g of the way from straight')
        x, more = self._loaded(x, held, points, springs, max_iterations)
        return x, used + more

    def _newton(self, x, held, points, springs, max_iterations):
        x = x.copy()
        limit, converged = self._step_scales()
        smallest, since = math.inf, 0
        for iteration in range(1, max_iterations + 1):
            grad, matrix = self._assemble(x, held, points, springs)
            try:
                lu = scipy.sparse.linalg.splu(matrix)
            except RuntimeError:
                raise StaticsError('the disk statics is singular at this state (a mechanism: '
                                   'nothing holds some disk or rod)') from None
            step = lu.solve(-grad)
            if not np.all(np.isfinite(step)):
                raise StaticsError('the disk statics produced a non-finite step')
            biggest = np.max(np.abs(step[self.geometric]) / limit, initial=0.0)
            if biggest <= 1.0 and biggest < 0.7 * smallest:
                smallest, since = biggest, iteration
            elif smallest < math.inf and iteration - since >= STALL_ITERATIONS:
                raise StaticsError('the disk statics stalled: Newton\'s steps stopped shrinking '
                                   'for %d iterations' % STALL_ITERATIONS)
            if biggest > 1.0:          # keep Newton in its basin (and inside the holes)
                step *= 1.0 / biggest
            self._advance(x, step)
            if self.gap > 0:
                self._clip_holes(x, step)
            if np.max(np.abs(step[self.geometric]) / converged, initial=0.0) < 1e-11:
                self._check(x)
                # The factorisation one step of 1e-11 before: the tangent of the solution.
                self._factor = (x.copy(), points, springs, lu)
                return x, iteration
        raise StaticsError('the disk statics did not converge in %d Newton iterations'
                           % max_iterations)

    def _advance(self, x, step):
        """Move the state x by a Newton step (in place)."""
        x += step

    def tangent(self, state):
        """The factorised tangent system at a state (that of its solve when it is the last)."""
        points = self._load_points(state.loads)
        springs = self._springs(1.0)
        if self._factor is not None:
            x, done_points, done_springs, lu = self._factor
            same_loads = len(points) == len(done_points) and all(
                a[0] == b[0] and a[1] == b[1] and np.array_equal(a[2], b[2])
                for a, b in zip(points, done_points, strict=True))
            if same_loads and done_springs == springs and np.array_equal(x, state.unknowns):
                return lu
        _, matrix = self._assemble(state.unknowns, self.held_lengths(), points, springs)
        try:
            return scipy.sparse.linalg.splu(matrix)
        except RuntimeError:
            raise StaticsError('the disk statics is singular at this state (a mechanism: '
                               'nothing holds some disk or rod)') from None
