"""Disk-resolved statics of the arm, planar (bending in the y-z plane of dsbeam_base).

What the continuous tiers leave out (model.md section 8 treats the disks as a continuous
constraint): each rod is an elastic beam of its own between the guide disks, the disks are rigid
bodies on the backbone's joints, and the rods slide through holes that may have clearance.

Model
-----
- Stations: the guide exit (s = 0, clamped) and the exposed disks at s_k = L - (K - k) p. Station
  k has position p_k (y, z) and tangent angle theta_k (the paper's theta, positive towards +y:
  tangent t = (sin theta, cos theta), lateral n = (cos theta, -sin theta)).
- Backbone: between stations k and k+1 one rolling-contact joint at the middle, inextensible:
  p_{k+1} = p_k + h_k/2 (t_k + t_{k+1}) + r (theta_{k+1} - theta_k) n_k (a semi-cylinder of
  radius r rolling on the disk face; r = 0 is a pin), imposed by Lagrange multipliers; an
  optional bending stiffness of each joint. The backbone slides in the guide by e (the first
  segment is h_0 + e long) while any rod is held.
- Rods: rod j passes station k at the hole p_k + (d_jk + delta_jk) n_k, d_jk its body offset's
  in-plane part, delta_jk its place in the hole (zero with ideal holes; with clearance c,
  |delta| <= c / 2 by a stiff one-sided spring, reached by continuation). It is clamped in the
  guide and in the distal disk along its own groove (angle theta + atan d'_y) and otherwise free
  to turn in the holes. Between two holes it is a beam of m Hermite elements about its chord,
  with the chord's corotational frame: bending energy EI m / c * 1/2 U^T B U in the end and
  node slopes and the node deflections over the element length, U.
- Rod length: the chords plus the bow, sum sqrt(c^2 + dx^2) + c/m 1/2 U^T G U (dx the out-of-plane
  run of the rod over the bay); frictionless holes carry one tension T_j along each rod, the
  mixed form T_j (l_j - l0_j) - T_j^2 / (2 k_j), k_j = EA / l0_j (``rigid``: EA x 1e6; ``free``
  rods carry no tension).

The equilibrium is a stationary point of the Lagrangian, found by Newton's method on the sparse
symmetric system (every term's gradient and Hessian analytic), with the load applied in steps
if a full step fails and the clearance springs stiffened by continuation. The tangent system at
the equilibrium gives the compliance at any s, the softest modes and, with the per-bay
eigenvalue of the same elements, each bay's buckling load.
"""

import dataclasses
import math

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from .disk_terms import (
    BayConstants,
    bay_matrices,
    bay_terms,
    joint_terms,
    pinned_bay_factor,
    smooth_ramp,
)
from .loads import PointLoad, StaticsError, parse_loads
from .validation import KinematicsError, finite_array

RIGID_FACTOR = 1e6          # ``rigid`` racks: EA times this (the tension stays determinate)
CONTACT_FACTOR = 1e3        # hole wall stiffness, in units of one bay's 12 EI / p^3
FREE_PLAY_FACTOR = 1e-5     # centring spring inside the clearance, in one bay's 12 EI / p^3


def _scaled(points, t):
    """Load points with their forces times t."""
    return [(station, lever, force * t) for station, lever, force in points]


@dataclasses.dataclass(frozen=True)
class DiskEquilibrium:
    """A solved equilibrium of :class:`PlanarDiskModel`.

    Attributes
    ----------
    s : ndarray (K + 1,)            station arc lengths [m] (guide exit first)
    positions : ndarray (K + 1, 3)  station positions in dsbeam_base (x = 0) [m]
    angles : ndarray (K + 1,)       station tangent angles, towards +y [rad]
    tensions : ndarray (R,)         rod tensions [N] (zero for free rods)
    slide : float                   the backbone's slide out of the guide from L [m]
    hole_offsets : ndarray (R, K+1) rod places in their holes, delta [m]
    iterations : int                Newton iterations (all load steps)
    """

    s: np.ndarray
    positions: np.ndarray
    angles: np.ndarray
    tensions: np.ndarray
    slide: float
    hole_offsets: np.ndarray
    iterations: int
    unknowns: np.ndarray = dataclasses.field(repr=False, default=None)
    loads: tuple = ()


    @property
    def tip_position(self):
        """Distal disk position [m], shape (3,)."""
        return self.positions[-1]

    @property
    def tip_angle(self):
        """Distal disk tangent angle, towards +y [rad]."""
        return float(self.angles[-1])


class PlanarDiskModel:
    """The planar disk-resolved statics of one :class:`~.disk_design.DiskDesign`.

    Parameters
    ----------
    design : DiskDesign
        Its ``a`` and ``b`` (x components; y components must be zero: the model bends in the
        y-z plane) give the unloaded shape whose held rod lengths are kept, as the elastic tier
        keeps them, and the start of every solve.
    held_lengths : array_like (R,), optional
        Unstretched rod lengths from the guide plane to the distal disk [m], instead.
    """

    def __init__(self, design, held_lengths=None):
        if design.a[1] != 0.0 or design.b[1] != 0.0:
            raise KinematicsError('the planar disk model bends in the y-z plane: a and b must '
                                  'have y components 0, got a = %s, b = %s'
                                  % (list(design.a), list(design.b)))
        self.design = design
        self.s = design.stations
        self.k = len(self.s) - 1
        self.h = np.diff(self.s)
        rods = design.rods
        self.held = np.array([r.held for r in rods])
        self.r = len(rods)
        offsets = design.offsets(self.s)                 # (R, K+1, 2): (x, y)
        self.d = offsets[:, :, 1]
        self.dx = np.diff(offsets[:, :, 0], axis=1)      # out-of-plane run per bay (R, K)
        slopes = design.slopes()
        self.slope_y = slopes[:, 1]
        self.beta = np.arctan(self.slope_y)
        self.m = design.bay_elements
        self.bay_b, self.bay_g = bay_matrices(self.m)
        self.ei = design.rod_ei
        stiff = self.ei * 12 / design.disk_pitch ** 3
        self.contact_stiffness = CONTACT_FACTOR * stiff
        self.free_play_stiffness = FREE_PLAY_FACTOR * stiff
        self.gap = design.hole_clearance / 2
        self._index()
        self._bay_setup()
        self._held = None
        self._held_given = held_lengths is not None
        self._factor = None     # (unknowns, loads, LU) of the last converged Newton solve
        if held_lengths is not None:
            held = finite_array('held_lengths', held_lengths, (self.r,))
            if np.any(held <= 0):
                raise KinematicsError('held_lengths must be positive [m], got %s' % held)
            self._held = held

    # ------------------------------------------------------------------------------ indexing
    def _index(self):
        k, r, m = self.k, self.r, self.m
        count = 0

        def take(shape):
            nonlocal count
            size = int(np.prod(shape))
            out = np.arange(count, count + size).reshape(shape)
            count += size
            return out
        self.i_theta = np.concatenate([[-1], take((k,))])                   # (K+1,)
        self.i_p = np.concatenate([[[-1, -1]], take((k, 2))])               # (K+1, 2)
        self.i_e = take(()) if self.held.any() else -1
        gamma = np.full((r, k + 1), -1)
        gamma[:, 1:k] = take((r, k - 1))
        self.i_gamma = gamma
        delta = np.full((r, k + 1), -1)
        if self.gap > 0:
            delta[:, 1:k] = take((r, k - 1))
        self.i_delta = delta
        self.i_sub = take((r, k, 2 * (m - 1)))
        tension = np.full(r, -1)
        tension[self.held] = take((int(self.held.sum()),))
        self.i_t = tension
        self.i_lambda = take((k, 2))
        self.size = count
        # Geometric unknowns (not the tensions and multipliers): Newton's step is judged on them.
        geometric = np.ones(count, dtype=bool)
        geometric[self.i_lambda.ravel()] = False
        geometric[tension[tension >= 0]] = False
        self.geometric = geometric

    def _bay_setup(self):
        """Local index table (bays, 12 + 2(m-1)) and the constants of every bay."""
        k, r, m = self.k, self.r, self.m
        jj, kk = np.meshgrid(np.arange(r), np.arange(k), indexing='ij')
        jj, kk = jj.ravel(), kk.ravel()
        cols = [self.i_p[kk, 0], self.i_p[kk, 1], self.i_theta[kk], self.i_delta[jj, kk],
                self.i_p[kk + 1, 0], self.i_p[kk + 1, 1], self.i_theta[kk + 1],
                self.i_delta[jj, kk + 1], self.i_gamma[jj, kk], self.i_gamma[jj, kk + 1],
                np.where(kk == 0, self.i_e, -1)]
        sub = self.i_sub[jj, kk]                                           # (nb, 2(m-1))
        tens = self.i_t[jj]
        self.bay_index = np.column_stack(cols + [sub, tens]).astype(int)
        # Values for fixed entries: the rod's groove angle where gamma is clamped.
        shift = np.zeros(self.bay_index.shape)
        shift[:, 8] = np.where(kk == 0, self.beta[jj], 0.0)
        distal = kk == k - 1
        self.bay_index[distal, 9] = self.i_theta[k]          # gamma_B = theta_K + beta
        shift[distal, 9] = self.beta[jj[distal]]
        self.bay_shift = shift
        self.bay_rod, self.bay_k = jj, kk
        self.bay_dA, self.bay_dB = self.d[jj, kk], self.d[jj, kk + 1]
        self.bay_dx = self.dx[jj, kk]
        self.bay_eslope = np.where(kk == 0, self.slope_y[jj], 0.0)
        # eta = (alpha, gamma_A, gamma_B, sub...); U = M eta.
        n_eta = 3 + 2 * (m - 1)
        mm = np.zeros((2 * m, n_eta))
        mm[0, 0], mm[0, 1] = -1, 1
        mm[1, 0], mm[1, 2] = -1, 1
        mm[2:, 3:] = np.eye(2 * (m - 1))
        self.bay_constants = BayConstants(self.bay_dA, self.bay_dB, self.bay_dx,
                                          self.bay_eslope, self.ei, m, mm.T @ self.bay_b @ mm,
                                          mm.T @ self.bay_g @ mm)

    # ------------------------------------------------------------------------------ pieces
    def _gather(self, x, index, shift=None):
        ext = np.append(x, 0.0)
        vals = ext[index]
        return vals if shift is None else vals + shift

    def _bays(self, x, want_hessian=True):
        """Energy, gradient, Hessian and length of every bay (see :func:`.disk_terms.bay_terms`)."""
        v = self._gather(x, self.bay_index, self.bay_shift)
        tension = np.where(self.bay_index[:, -1] >= 0, v[:, -1], 0.0)
        return bay_terms(v, tension, self.bay_constants, want_hessian)

    def _joints(self, x):
        """The joints' local index table, gradient, Hessian and constraint values."""
        ks = np.arange(self.k)
        index = np.column_stack([self.i_p[ks], self.i_theta[ks], self.i_p[ks + 1],
                                 self.i_theta[ks + 1], np.where(ks == 0, self.i_e, -1),
                                 self.i_lambda])
        grad, hess, cons = joint_terms(self._gather(x, index), self.h,
                                       self.design.rolling_radius)
        return index, grad, hess, cons

    def _assemble(self, x, held_lengths, loads, springs=None):
        rows, cols, vals = [], [], []
        grad = np.zeros(self.size + 1)

        def add(index, g, hmat):
            np.add.at(grad, index.ravel(), g.ravel())
            rr = np.broadcast_to(index[:, :, None], hmat.shape)
            cc = np.broadcast_to(index[:, None, :], hmat.shape)
            keep = (rr >= 0) & (cc >= 0)
            rows.append(rr[keep])
            cols.append(cc[keep])
            vals.append(hmat[keep])
        _, g_bay, h_bay, _ = self._bays(x)
        add(self.bay_index, g_bay, h_bay)
        j_index, g_joint, h_joint, _ = self._joints(x)
        add(j_index, g_joint, h_joint)
        # Rod tensions: -l0 T - 1/2 T^T (diag(1 / k) + C) T, C the out-of-plane bending.
        held = np.flatnonzero(self.held)
        if held.size:
            t_index = self.i_t[held]
            tension = x[t_index]
            flexibility = np.diag(self._compliance()[held]) + self._out_of_plane()[
                np.ix_(held, held)]
            add(t_index[None], (-held_lengths[held] - flexibility @ tension)[None],
                -flexibility[None])
        # Joint bending stiffness.
        kb = self.design.joint_bending_stiffness
        if kb > 0:
            ks = np.arange(self.k)
            index = np.column_stack([self.i_theta[ks], self.i_theta[ks + 1]])
            th = self._gather(x, index)
            turn = th[:, 1] - th[:, 0]
            add(index, kb * np.column_stack([-turn, turn]),
                kb * np.array([[1.0, -1.0], [-1.0, 1.0]])[None].repeat(self.k, 0))
        # Clearance: the hole walls (one-sided, rounded over a tenth of the play) and a faint
        # centring spring inside it (no free play).
        if self.gap > 0:
            contact, centring = springs
            index = self.i_delta[:, 1:self.k].reshape(-1, 1)
            dl = x[index[:, 0]]
            g = centring * dl
            hd = np.full(len(dl), centring)
            for side in (1.0, -1.0):
                ramp, slope, bend = smooth_ramp(side * dl - self.gap, self.gap / 10)
                g = g + side * contact * ramp * slope
                hd = hd + contact * (slope * slope + ramp * bend)
            add(index, g[:, None], hd[:, None, None])
        # External loads: -F . r on the station carrying each load point.
        for station, lever, force in loads:
            index = np.array([[self.i_p[station, 0], self.i_p[station, 1],
                               self.i_theta[station]]])
            th = self._gather(x, index)[0, 2]
            n = np.array([math.cos(th), -math.sin(th)])
            t = np.array([math.sin(th), math.cos(th)])
            g = np.array([[-force[0], -force[1], -lever * force @ n]])
            hmat = np.zeros((1, 3, 3))
            hmat[0, 2, 2] = lever * force @ t
            add(index, g, hmat)
        rows, cols, vals = (np.concatenate(a) for a in (rows, cols, vals))
        matrix = scipy.sparse.csc_matrix((vals, (rows, cols)), shape=(self.size, self.size))
        return grad[:self.size], matrix

    def system(self, unknowns, loads=(), stage=1.0):
        """The Lagrangian's gradient (size,) and Hessian (sparse, size x size) at ``unknowns``.

        ``stage`` in [0, 1]: where in the clearance continuation (1: the final hole walls).
        What Newton's method and the tangent quantities use; public for checks of the model.
        """
        points = self._load_points(parse_loads(loads, self.design.length))
        return self._assemble(np.asarray(unknowns, dtype=float), self.held_lengths(), points,
                              self._springs(stage))

    def _compliance(self):
        """1 / k_j of every rod [m/N] (zero for free rods: they are not in the system)."""
        ea = self.design.rod_ea * (RIGID_FACTOR if self.design.racks == 'rigid' else 1.0)
        return np.where(self.held, self._rest_lengths() / ea, 0.0)

    def _out_of_plane(self):
        """C (R, R) [m/N]: rod length change per tension through out-of-plane bending.

        Tensions whose moment about the bending plane is not zero bend the arm out of it, the
        rod bundle's x-z curvature EI kappa_x(s) = -sum_j T_j d_jx(s) (continuous: the disks'
        resolution out of plane is not modelled), which lengthens rod i by -int kappa_x d_ix:
        C_ij = int d_ix d_jx ds / EI, the complementary energy 1/2 T^T C T of that bending. Zero
        for a layout without out-of-plane offsets; it keeps a layout that is not mirror-symmetric
        about the plane (the triangle's convergent racks) from taking tensions it cannot hold.
        """
        if not hasattr(self, '_oop'):
            nodes, weights = np.polynomial.legendre.leggauss(16)
            length = self.design.length
            s = (nodes + 1) * length / 2
            dx = self.design.offsets(s)[:, :, 0]                    # (R, 16)
            ei = self.design.total_ei + (self.design.joint_bending_stiffness
                                         * self.design.disk_pitch)
            self._oop = (dx * weights) @ dx.T * (length / 2) / ei
        return self._oop

    # -------------------------------------------------------------------------- the shapes
    def _rest_lengths(self):
        """The held rods' lengths along the unloaded continuous shape (model.md section 4)."""
        if not hasattr(self, '_rest'):
            nodes, weights = np.polynomial.legendre.leggauss(64)
            length = self.design.length
            s = (nodes + 1) * length / 2
            kappa = self.design.a[0] * -1 + self.design.b[0] * -1 * s   # planar: kappa = -u_x
            off = self.design.offsets(s)
            slopes = self.design.slopes()
            w = 1 - kappa[None] * off[:, :, 1]
            self._rest = (np.sqrt(w ** 2 + np.sum(slopes ** 2, 1)[:, None]) @ weights) * (
                length / 2)
        return self._rest

    def unloaded_tensions(self):
        """Rod tensions [N] that hold the unloaded shape in the continuous model.

        EI kappa(s) = sum_j T_j d_jy(s) and zero out-of-plane moment and axial load, the
        smallest such set (held rods only), as :func:`.statics.tension_map` for the racks.
        """
        held = np.flatnonzero(self.held)
        kappa0, kappa1 = -self.design.a[0], -self.design.b[0]
        if not held.size:
            if kappa0 or kappa1:
                raise KinematicsError('a bent unloaded shape needs held rods: every rod is free')
            return np.zeros(self.r)
        ei = self.design.total_ei + self.design.joint_bending_stiffness * self.design.disk_pitch
        off0 = self.design.offsets([0.0])[:, 0]
        slopes = self.design.slopes()
        stretch = np.sqrt(1 + np.sum(slopes ** 2, 1))
        rows = np.vstack([off0[held, 1], slopes[held, 1], off0[held, 0], slopes[held, 0],
                          1 / stretch[held]])
        rhs = np.array([ei * kappa0, ei * kappa1, 0.0, 0.0, 0.0])
        out = np.zeros(self.r)
        out[held] = np.linalg.lstsq(rows, rhs, rcond=None)[0]
        return out

    def initial_guess(self):
        """Unknowns of the unloaded continuous shape sampled at the stations."""
        x = np.zeros(self.size)
        kappa0, kappa1 = -self.design.a[0], -self.design.b[0]
        theta = kappa0 * self.s + kappa1 * self.s ** 2 / 2
        r = self.design.rolling_radius
        p = np.zeros(2)
        for k in range(self.k):
            t0 = np.array([math.sin(theta[k]), math.cos(theta[k])])
            t1 = np.array([math.sin(theta[k + 1]), math.cos(theta[k + 1])])
            n0 = np.array([math.cos(theta[k]), -math.sin(theta[k])])
            p = p + self.h[k] / 2 * (t0 + t1) + r * (theta[k + 1] - theta[k]) * n0
            x[self.i_p[k + 1]] = p
            x[self.i_theta[k + 1]] = theta[k + 1]
        interior = self.i_gamma[:, 1:self.k]
        x[interior] = theta[None, 1:self.k] + self.beta[:, None]
        held = self.i_t >= 0
        x[self.i_t[held]] = self.unloaded_tensions()[held]
        return x

    def held_lengths(self):
        """Unstretched held lengths l0 (R,) [m]: those given, or the default.

        The default: the unloaded shape's rod lengths less the stretch of the tensions that
        hold it (the racks held as the elastic tier holds them). Free rods' entries are unused.
        """
        if self._held is None:
            self._held = self._rest_lengths() - self._compliance() * self.unloaded_tensions()
        return self._held

    # ------------------------------------------------------------------------------- solve
    def _load_points(self, loads):
        """(station, lever, force (y, z)) of each point load; the guide's segment carries none."""
        out = []
        for load in loads:
            if load.force[0] != 0.0:
                raise KinematicsError('the planar disk model takes forces in the y-z plane: load '
                                      'at s = %g has fx = %g' % (load.s, load.force[0]))
            k = int(np.clip(np.searchsorted(self.s, load.s, side='right') - 1, 0, self.k - 1))
            if load.s <= self.s[k] + self.h[k] / 2:
                station, lever = k, load.s - self.s[k]
            else:
                station, lever = k + 1, -(self.s[k + 1] - load.s)
            if station == 0:
                continue      # rigid with the clamped guide: it moves nothing
            out.append((station, lever, np.asarray(load.force[1:], dtype=float)))
        return out

    def solve(self, loads=(), initial=None, max_iterations=60):
        """The equilibrium under point loads (in the y-z plane, dsbeam_base) [N].

        Parameters
        ----------
        loads : sequence of PointLoad or {"s": s, "force": [0, fy, fz]}
        initial : DiskEquilibrium, optional
            A solution to start from.

        Raises
        ------
        StaticsError
            When Newton's method does not converge even in load steps, or the solution folds.
        """
        loads = parse_loads(loads, self.design.length)
        points = self._load_points(loads)
        held = self.held_lengths()
        x = initial.unknowns.copy() if initial is not None else self.initial_guess()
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
        straight = PlanarDiskModel(dataclasses.replace(self.design, a=(0.0, 0.0),
                                                       b=(0.0, 0.0)))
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
        holes = self.i_delta[self.i_delta >= 0]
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
            if biggest > 1.0:          # keep Newton in its basin (and inside the holes)
                step *= 1.0 / biggest
            x += step
            if self.gap > 0:
                # A rod never goes through its hole's wall: Newton's step would otherwise jump
                # across the rounded wall into a deep penetration and back.
                bound = self.gap * 1.1
                clipped = np.clip(x[holes], -bound, bound)
                step[holes] -= x[holes] - clipped
                x[holes] = clipped
            if np.max(np.abs(step[self.geometric]) / converged, initial=0.0) < 1e-11:
                self._check(x)
                # The factorisation one step of 1e-11 before: the tangent of the solution.
                self._factor = (x.copy(), points, springs, lu)
                return x, iteration
        raise StaticsError('the disk statics did not converge in %d Newton iterations'
                           % max_iterations)

    def _step_scales(self):
        """Per geometric unknown: the largest Newton step and the convergence unit.

        Angles (and the element slopes and deflections over their length) 0.2 rad and 1 rad;
        positions and the slide 0.2 L and L; a rod's place in its hole half the play and L.
        """
        length = self.design.length
        limit = np.full(self.size, 0.2 * length)
        unit = np.full(self.size, length)
        angles = np.concatenate([self.i_theta[1:], self.i_gamma[self.i_gamma >= 0],
                                 self.i_sub.ravel()])
        limit[angles], unit[angles] = 0.2, 1.0
        if self.gap > 0:
            limit[self.i_delta[self.i_delta >= 0]] = self.gap / 2
        return limit[self.geometric], unit[self.geometric]

    def _check(self, x):
        """Refuse a solution whose neighbouring disks would pass through each other."""
        theta = x[self.i_theta[1:]]
        turn = np.abs(np.diff(np.concatenate([[0.0], theta])))
        # Two disks of radius r (the farthest hole and its rod) a segment h apart touch at
        # their rims once the joint between them turns 2 atan(h / 2r).
        offsets = self.design.offsets(self.s)
        radius = np.max(np.hypot(offsets[:, :, 0], offsets[:, :, 1]), axis=0)
        radius = np.maximum(radius, 1e-9) + self.design.rod_diameter / 2
        limit = np.minimum(2 * np.arctan(self.h / (radius[:-1] + radius[1:])), np.pi / 2)
        worst = int(np.argmax(turn / limit))
        if turn[worst] >= limit[worst]:
            raise StaticsError('the solution folds the arm: the joint at s = %.4g m turns %.3g '
                               'rad, past %.3g rad where its disks touch; reduce the load'
                               % (self.s[worst] + self.h[worst] / 2, turn[worst], limit[worst]))

    def _result(self, x, iterations, loads):
        theta = np.concatenate([[0.0], x[self.i_theta[1:]]])
        pos = np.zeros((self.k + 1, 3))
        pos[1:, 1:] = x[self.i_p[1:]]
        tensions = np.zeros(self.r)
        tensions[self.held] = x[self.i_t[self.held]]
        delta = np.where(self.i_delta >= 0, np.append(x, 0.0)[self.i_delta], 0.0)
        slide = float(x[self.i_e]) if self.i_e >= 0 else 0.0
        return DiskEquilibrium(self.s.copy(), pos, theta, tensions, slide, delta, iterations,
                               x.copy(), tuple(loads))

    # ------------------------------------------------------------------ tangent quantities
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
        return scipy.sparse.linalg.splu(matrix)

    def _point_map(self, state, s_values):
        """(len(s) * 3, size) map from unknowns to (y, z, theta) of backbone points at s."""
        rows = np.zeros((3 * len(s_values), self.size))
        x = state.unknowns
        for i, s in enumerate(s_values):
            k = int(np.clip(np.searchsorted(self.s, s, side='right') - 1, 0, self.k - 1))
            if s <= self.s[k] + self.h[k] / 2:
                station, lever = k, s - self.s[k]
            else:
                station, lever = k + 1, -(self.s[k + 1] - s)
            if station == 0:
                continue
            th = x[self.i_theta[station]]
            rows[3 * i, self.i_p[station, 0]] = 1.0
            rows[3 * i + 1, self.i_p[station, 1]] = 1.0
            rows[3 * i:3 * i + 2, self.i_theta[station]] = lever * np.array(
                [math.cos(th), -math.sin(th)])
            rows[3 * i + 2, self.i_theta[station]] = 1.0
        return rows

    def compliance(self, state, s_values, lu=None):
        """Tangent compliance at arc lengths s: (len(s), 3, 3) in (y, z, theta) [m/N, rad/N m].

        Entry [i, a, b]: the displacement a of point i per unit force (or moment) b at point i.
        """
        s_values = np.atleast_1d(np.asarray(s_values, dtype=float))
        if np.any(s_values < 0) or np.any(s_values > self.design.length * (1 + 1e-12)):
            raise KinematicsError('compliance points must lie in [0, L = %g] m, got %s'
                                  % (self.design.length, s_values))
        lu = lu or self.tangent(state)
        rows = self._point_map(state, s_values)
        response = lu.solve(rows.T.copy())           # (size, 3n)
        full = rows @ response
        n = len(s_values)
        return np.stack([full[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(n)])

    def stiffness(self, state, s, direction, lu=None):
        """Tangent stiffness [N/m] at s along a (y, z) direction: force over displacement."""
        direction = np.asarray(direction, dtype=float)
        direction = direction / np.linalg.norm(direction)
        c = self.compliance(state, [s], lu)[0][:2, :2]
        moved = direction @ c @ direction
        return math.inf if moved <= 0 else 1.0 / moved

    def softest_modes(self, state, count=3, lu=None):
        """The softest lateral modes of the stations: [(stiffness N/m, shape (K,)), ...].

        Eigenvectors of the stations' lateral compliance matrix (unit force patterns over the
        exposed disks); the stiffness is 1 / eigenvalue, softest first.
        """
        lu = lu or self.tangent(state)
        rows = np.zeros((self.k, self.size))
        rows[np.arange(self.k), self.i_p[1:, 0]] = 1.0
        c = rows @ lu.solve(rows.T.copy())
        c = (c + c.T) / 2
        values, vectors = np.linalg.eigh(c)
        order = np.argsort(values)[::-1][:count]
        return [(1.0 / values[i] if values[i] > 0 else math.inf, vectors[:, i] *
                 np.sign(vectors[np.argmax(np.abs(vectors[:, i])), i])) for i in order]

    def bay_buckling(self, state):
        """Buckling load factor of every bay (R, K): P_cr / compression (inf in tension).

        P_cr = f_m EI / c^2 of a bay pinned in its two holes (f_m -> pi^2, the same elements as
        the solve), c its chord at the equilibrium.
        """
        v = self._gather(state.unknowns, self.bay_index, self.bay_shift)
        oa, ob = self.bay_dA + v[:, 3], self.bay_dB + v[:, 7]
        na = np.stack([np.cos(v[:, 2]), -np.sin(v[:, 2])], 1)
        nbv = np.stack([np.cos(v[:, 6]), -np.sin(v[:, 6])], 1)
        dvec = v[:, 4:6] + ob[:, None] * nbv - v[:, 0:2] - oa[:, None] * na
        chord = np.hypot(dvec[:, 0], dvec[:, 1]).reshape(self.r, self.k)
        critical = pinned_bay_factor(self.m) * self.ei / chord ** 2
        compression = -state.tensions[:, None]
        # A compression below 1e-9 of the bay's critical load is the solver's rounding.
        return np.where(compression > 1e-9 * critical,
                        critical / np.maximum(compression, 1e-300), np.inf)


__all__ = ['DiskEquilibrium', 'PlanarDiskModel', 'PointLoad', 'StaticsError', 'bay_matrices',
           'pinned_bay_factor']
