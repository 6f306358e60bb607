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
import functools
import math

import numpy as np

from .disk_design import needs_3d
from .disk_solver import DiskSolver, SparseSystem, UnknownCounter
from .disk_terms import (
    BayConstants,
    bay_matrices,
    bay_terms,
    joint_terms,
    pinned_bay_factor,
    smooth_ramp,
)
from .loads import PointLoad, StaticsError
from .validation import KinematicsError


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


class PlanarDiskModel(DiskSolver):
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
        reason = needs_3d(design)
        if reason:
            raise KinematicsError('the planar disk model bends in the y-z plane with '
                                  'torsionally rigid joints; this design needs the 3D model: '
                                  '%s' % reason)
        super().__init__(design, held_lengths)
        offsets = design.offsets(self.s)                 # (R, K+1, 2): (x, y)
        self.d = offsets[:, :, 1]
        self.dx = np.diff(offsets[:, :, 0], axis=1)      # out-of-plane run per bay (R, K)
        slopes = design.slopes()
        self.slope_y = slopes[:, 1]
        self.beta = np.arctan(self.slope_y)
        self.bay_b, self.bay_g = bay_matrices(self.m)
        self._index()
        self._bay_setup()

    # ------------------------------------------------------------------------------ indexing
    def _index(self):
        k, r, m = self.k, self.r, self.m
        counter = UnknownCounter()
        take = counter.take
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
        self.size = count = counter.count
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
        system = SparseSystem(self.size)
        add = system.add
        _, g_bay, h_bay, _ = self._bays(x)
        add(self.bay_index, g_bay, h_bay)
        j_index, g_joint, h_joint, _ = self._joints(x)
        add(j_index, g_joint, h_joint)
        # Rod tensions: -l0 T - 1/2 T^T (diag(1 / k) + C) T, C the out-of-plane bending.
        held = np.flatnonzero(self.held)
        if held.size:
            t_index = self.i_t[held]
            tension = x[t_index]
            flexibility = np.diag(self._compliance()[held]) + self._out_of_plane[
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
        return system.result()

    @functools.cached_property
    def _out_of_plane(self):
        """C (R, R) [m/N]: rod length change per tension through out-of-plane bending.

        Tensions whose moment about the bending plane is not zero bend the arm out of it, the
        rod bundle's x-z curvature EI kappa_x(s) = -sum_j T_j d_jx(s) (continuous: the disks'
        resolution out of plane is not modelled), which lengthens rod i by -int kappa_x d_ix:
        C_ij = int d_ix d_jx ds / EI, the complementary energy 1/2 T^T C T of that bending. Zero
        for a layout without out-of-plane offsets; it keeps a layout that is not mirror-symmetric
        about the plane (the triangle's convergent racks) from taking tensions it cannot hold.
        """
        nodes, weights = np.polynomial.legendre.leggauss(16)
        length = self.design.length
        s = (nodes + 1) * length / 2
        dx = self.design.offsets(s)[:, :, 0]                    # (R, 16)
        ei = self.design.total_ei + self.design.joint_bending_stiffness * self.design.disk_pitch
        return (dx * weights) @ dx.T * (length / 2) / ei

    # -------------------------------------------------------------------------- the shapes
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

    def _load_force(self, load):
        """A load's force (y, z): the planar model takes none out of its plane."""
        if load.force[0] != 0.0:
            raise KinematicsError('the planar disk model takes forces in the y-z plane: load '
                                  'at s = %g has fx = %g' % (load.s, load.force[0]))
        return np.asarray(load.force[1:], dtype=float)

    def _clip_holes(self, x, step):
        """A rod never goes through its hole's wall (in place, the step with it).

        Newton's step would otherwise jump across the rounded wall into a deep penetration
        and back.
        """
        holes = self.i_delta[self.i_delta >= 0]
        bound = self.gap * 1.1
        clipped = np.clip(x[holes], -bound, bound)
        step[holes] -= x[holes] - clipped
        x[holes] = clipped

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
        self._refuse_folds(np.abs(np.diff(np.concatenate([[0.0], theta]))))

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
    def _point_map(self, state, s_values):
        """(len(s) * 3, size) map from unknowns to (y, z, theta) of backbone points at s."""
        rows = np.zeros((3 * len(s_values), self.size))
        x = state.unknowns
        for i, s in enumerate(s_values):
            station, lever = self._station_lever(s)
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
        s_values = self._check_points(s_values)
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
        return self._buckling_factors(chord, state.tensions)


__all__ = ['DiskEquilibrium', 'PlanarDiskModel', 'PointLoad', 'StaticsError', 'bay_matrices',
           'pinned_bay_factor']
