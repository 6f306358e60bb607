"""Disk-resolved statics of the arm in 3D: two bending planes, twist, out-of-plane loads.

The planar model (:mod:`.disk_statics`) in space, with what only space has:

- Stations: the guide exit (s = 0, clamped) and the exposed disks; station k has position p_k
  and rotation R_k (dsbeam_base), R_k = R0_k exp([phi_k]x) with phi_k the unknown increment
  (the solver moves R0_k on after each Newton step, so phi_k = 0 wherever the terms are
  evaluated).
- Backbone: one rolling-contact joint per segment, at its middle, with rotation vector w_k in
  station k's frame: R_k+1 = R_k exp(w_k), p_k+1 = p_k + h_k/2 (R_k + R_k+1) e_z + r R_k
  (w_k,xy x e_z) (radius r rolling in both bending planes; r = 0 is a universal joint),
  imposed by Lagrange multipliers. The joint's twist w_k,z is zero (torsionally rigid, the
  default and the paper's coupling) or resisted by ``joint_torsion_stiffness``; an optional
  bending stiffness on w_k,xy. The backbone slides in the guide by e while any rod is held.
- Rods: rod j passes station k at the hole p_k + R_k (d_jk + delta_jk, 0), delta_jk its place
  in a hole of clearance c (|delta| <= c / 2, a one-sided wall on |delta|^2 reached by
  continuation, a faint centring spring inside). It is clamped in the guide and the distal
  disk along its groove, free to turn in the interior holes (gamma_jk, its direction there in
  the disk's frame), and between two holes a beam of m Hermite elements in each of its two
  bending planes about the chord (:func:`.disk_terms3d.bay_function`).
- Rod length, tension and sliding as in the planar model (one tension per held rod, the mixed
  form, frictionless holes). The held rods' own torsion, clamped at both ends and free to turn
  in the holes, resists the backbone's total twist sum_k w_k,z with sum_j G J / l_j.

Equilibrium: Newton's method on the Lagrangian's stationarity with the gradient and Hessian of
every term exact (CasADi's automatic differentiation of each term, :mod:`.disk_terms3d`), the
load in steps when a full step fails, the clearance by continuation (:mod:`.disk_solver`). The
tangent system gives the 6x6 compliance at any s, the softest lateral modes and each bay's
buckling load factor.
"""

import dataclasses
import functools
import math

import numpy as np

from .disk_design import needs_3d
from .disk_solver import DiskSolver, SparseSystem, UnknownCounter
from .disk_statics import PlanarDiskModel
from .disk_terms import smooth_ramp
from .disk_terms3d import (
    SERIES_LIMIT,
    TermFunctions,
    bay_function,
    joint_function,
    load_function,
)
from .loads import StaticsError
from .shape import magnus_exponent
from .so3 import exp_so3
from .validation import KinematicsError


@dataclasses.dataclass(frozen=True)
class SpatialDiskEquilibrium:
    """A solved equilibrium of :class:`SpatialDiskModel`.

    Attributes
    ----------
    s : ndarray (K + 1,)                station arc lengths [m] (guide exit first)
    positions : ndarray (K + 1, 3)      station positions in dsbeam_base [m]
    rotations : ndarray (K + 1, 3, 3)   station rotations (columns: the station's axes)
    joint_rotations : ndarray (K, 3)    each joint's rotation vector w_k [rad] (z: the twist)
    tensions : ndarray (R,)             rod tensions [N] (zero for free rods)
    slide : float                       the backbone's slide out of the guide from L [m]
    hole_offsets : ndarray (R, K+1, 2)  rod places in their holes, delta [m]
    iterations : int                    Newton iterations (all load steps)
    """

    s: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    joint_rotations: np.ndarray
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
    def tip_rotation(self):
        """Distal disk rotation, shape (3, 3)."""
        return self.rotations[-1]


class SpatialDiskModel(DiskSolver):
    """The 3D disk-resolved statics of one :class:`~.disk_design.DiskDesign`.

    Parameters
    ----------
    design : DiskDesign
        Its ``a`` and ``b`` (x, y curvature components) give the unloaded shape whose held rod
        lengths are kept, as the elastic tier keeps them, and the start of every solve.
    held_lengths : array_like (R,), optional
        Unstretched rod lengths from the guide plane to the distal disk [m], instead.
    """

    def __init__(self, design, held_lengths=None):
        super().__init__(design, held_lengths)
        self.offsets = design.offsets(self.s)             # (R, K+1, 2)
        self.slopes = design.slopes()                     # (R, 2)
        self.twist_stiffness = design.joint_torsion_stiffness
        self._index()
        self._bay_setup()
        self._bay_terms = TermFunctions(bay_function(self.m), len(self.bay_index))
        self._joint_terms = TermFunctions(joint_function(), self.k)

    # ------------------------------------------------------------------------------ indexing
    def _index(self):
        k, r, m = self.k, self.r, self.m
        counter = UnknownCounter()
        take = counter.take
        fixed = np.full((1, 3), -1)
        self.i_p = np.concatenate([fixed, take((k, 3))])
        self.i_phi = np.concatenate([fixed, take((k, 3))])
        w = np.full((k, 3), -1)
        w[:, :2] = take((k, 2))
        if self.twist_stiffness is not None:
            w[:, 2] = take((k,))
        self.i_w = w
        self.i_e = take(()) if self.held.any() else -1
        gamma = np.full((r, k + 1, 2), -1)
        gamma[:, 1:k] = take((r, k - 1, 2))
        self.i_gamma = gamma
        delta = np.full((r, k + 1, 2), -1)
        if self.gap > 0:
            delta[:, 1:k] = take((r, k - 1, 2))
        self.i_delta = delta
        self.i_sub = take((r, k, 4 * (m - 1)))
        tension = np.full(r, -1)
        tension[self.held] = take((int(self.held.sum()),))
        self.i_t = tension
        self.i_lambda = take((k, 6))
        self.size = count = counter.count
        geometric = np.ones(count, dtype=bool)
        geometric[self.i_lambda.ravel()] = False
        geometric[tension[tension >= 0]] = False
        self.geometric = geometric
        # The state vector: the unknowns, then the stations' current rotations R0 (row-major).
        self.i_rot = count + np.arange(9 * (k + 1)).reshape(k + 1, 9)

    def _bay_setup(self):
        """Local index table (bays, 21 + 4(m-1) + 1), fixed values and constants per bay."""
        k, r = self.k, self.r
        jj, kk = np.meshgrid(np.arange(r), np.arange(k), indexing='ij')
        jj, kk = jj.ravel(), kk.ravel()
        cols = [self.i_p[kk], self.i_phi[kk], self.i_delta[jj, kk], self.i_p[kk + 1],
                self.i_phi[kk + 1], self.i_delta[jj, kk + 1], self.i_gamma[jj, kk],
                self.i_gamma[jj, kk + 1], np.where(kk == 0, self.i_e, -1)[:, None],
                self.i_sub[jj, kk], self.i_t[jj][:, None]]
        self.bay_index = np.column_stack(cols).astype(int)
        # The clamped ends' directions: the rod's groove in the guide and in the distal disk.
        shift = np.zeros(self.bay_index.shape)
        shift[kk == 0, 16:18] = self.slopes[jj[kk == 0]]
        distal = kk == k - 1
        shift[distal, 18:20] = self.slopes[jj[distal]]
        self.bay_shift = shift
        self.bay_rod, self.bay_k = jj, kk
        eslope = np.where((kk == 0)[:, None], self.slopes[jj], 0.0)
        self.bay_constants = np.column_stack([self.offsets[jj, kk], self.offsets[jj, kk + 1],
                                              eslope, np.full(len(jj), self.ei)])

    def _gather(self, x, index, shift=None):
        ext = np.append(x[:self.size], 0.0)
        vals = ext[index]
        return vals if shift is None else vals + shift

    def _rotations(self, x):
        """The stations' current rotations R0 (K + 1, 3, 3) from the state vector."""
        return x[self.i_rot].reshape(-1, 3, 3)

    # ------------------------------------------------------------------------------ pieces
    def _bays(self, x):
        """Gradient, Hessian and length of every bay."""
        rot = x[self.i_rot]
        consts = np.column_stack([self.bay_constants, rot[self.bay_k], rot[self.bay_k + 1]])
        grad, hess, length = self._bay_terms(self._gather(x, self.bay_index, self.bay_shift),
                                             consts)
        return grad, hess, np.ravel(length)

    def _joints(self, x):
        ks = np.arange(self.k)
        index = np.column_stack([self.i_p[ks], self.i_phi[ks], self.i_p[ks + 1],
                                 self.i_phi[ks + 1], self.i_w, np.where(ks == 0, self.i_e, -1),
                                 self.i_lambda])
        rot = x[self.i_rot]
        consts = np.column_stack([self.h, np.full(self.k, self.design.rolling_radius),
                                  rot[ks], rot[ks + 1]])
        grad, hess, cons = self._joint_terms(self._gather(x, index), consts)
        return index, grad, hess, cons

    @functools.cached_property
    def _rod_torsion(self):
        """sum_j G J / l_j [N m/rad] of the held rods: their own torsion against the twist."""
        gj = self.design.rod_shear_modulus * math.pi * self.design.rod_diameter ** 4 / 32
        return float(np.sum(np.where(self.held, gj / self._rest_lengths, 0.0)))

    def _assemble(self, x, held_lengths, loads, springs=None):
        system = SparseSystem(self.size)
        add = system.add
        g_bay, h_bay, _ = self._bays(x)
        add(self.bay_index, g_bay, h_bay)
        j_index, g_joint, h_joint, _ = self._joints(x)
        add(j_index, g_joint, h_joint)
        held = np.flatnonzero(self.held)
        if held.size:
            t_index = self.i_t[held]
            flexibility = self._compliance()[held]
            add(t_index[None], (-held_lengths[held] - flexibility * x[t_index])[None],
                -np.diag(flexibility)[None])
        kb = self.design.joint_bending_stiffness
        if kb > 0:
            index = self.i_w[:, :2]
            add(index, kb * x[index], kb * np.broadcast_to(np.eye(2), (self.k, 2, 2)))
        if self.twist_stiffness is not None:
            twist = self.i_w[:, 2]
            add(twist[:, None], self.twist_stiffness * x[twist][:, None],
                np.full((self.k, 1, 1), self.twist_stiffness))
            # The rods' own torsion against the total twist: 1/2 G (sum w_z)^2.
            total = float(np.sum(x[twist]))
            add(twist[None], np.full((1, self.k), self._rod_torsion * total),
                np.full((1, self.k, self.k), self._rod_torsion))
        if self.gap > 0:
            self._add_walls(add, x, springs)
        if loads:
            index = np.array([np.concatenate([self.i_p[st], self.i_phi[st]])
                              for st, _, _ in loads])
            rot = x[self.i_rot]
            consts = np.array([np.concatenate([force, [lever], rot[st]])
                               for st, lever, force in loads])
            g, h = _load_terms(len(loads))(self._gather(x, index), consts)
            add(index, g, h)
        return system.result()

    def _add_walls(self, add, x, springs):
        """Add the hole walls and the centring springs.

        Walls on q = (|delta|^2 - g^2) / 2g, one-sided and rounded over a tenth of the play,
        and a faint centring spring inside (no free play).
        """
        contact, centring = springs
        index = self.i_delta[:, 1:self.k].reshape(-1, 2)
        dl = x[index]
        gap = self.gap
        q = (np.sum(dl * dl, 1) - gap * gap) / (2 * gap)
        ramp, slope, bend = smooth_ramp(q, gap / 10)
        dq = dl / gap
        g = (contact * ramp * slope)[:, None] * dq + centring * dl
        hess = ((contact * (slope * slope + ramp * bend))[:, None, None]
                * np.einsum('bi,bj->bij', dq, dq)
                + (contact * ramp * slope / gap + centring)[:, None, None] * np.eye(2))
        add(index, g, hess)

    # ------------------------------------------------------------------------ solver hooks
    def _load_force(self, load):
        return np.asarray(load.force, dtype=float)

    def _advance(self, x, step):
        """Add a Newton step, then move every station's R0 on by its increment (phi -> 0)."""
        x[:self.size] += step
        phi = x[self.i_phi[1:]]
        rot = self._rotations(x)
        rot[1:] = rot[1:] @ exp_so3(phi)
        x[self.i_rot] = rot.reshape(-1, 9)
        x[self.i_phi[1:]] = 0.0

    def _clip_holes(self, x, step):
        """A rod never goes through its hole's wall (radially, in place, the step with it)."""
        index = self.i_delta[:, 1:self.k].reshape(-1, 2)
        dl = x[index]
        norm = np.linalg.norm(dl, axis=1)
        bound = self.gap * 1.1
        scale = np.where(norm > bound, bound / np.maximum(norm, 1e-300), 1.0)
        clipped = dl * scale[:, None]
        step[index] -= dl - clipped
        x[index] = clipped

    def _step_scales(self):
        """Largest Newton step and convergence unit per geometric unknown (as the planar)."""
        length = self.design.length
        limit = np.full(self.size, 0.2 * length)
        unit = np.full(self.size, length)
        angles = np.concatenate([self.i_phi[1:].ravel(), self.i_w[self.i_w >= 0],
                                 self.i_gamma[self.i_gamma >= 0], self.i_sub.ravel()])
        limit[angles], unit[angles] = 0.2, 1.0
        if self.gap > 0:
            limit[self.i_delta[self.i_delta >= 0]] = self.gap / 2
        return limit[self.geometric], unit[self.geometric]

    def _check(self, x):
        """Refuse a solution whose neighbouring disks would pass through each other."""
        w = np.where(self.i_w >= 0, np.append(x[:self.size], 0.0)[self.i_w], 0.0)
        self._refuse_folds(np.linalg.norm(w[:, :2], axis=1))
        if np.any(np.linalg.norm(w, axis=1) > SERIES_LIMIT):
            # Beyond it the rotation's series (disk_terms3d) would not be exact.
            raise StaticsError('a joint turns (and twists) by more than %g rad in all: no '
                               'equilibrium of this design within the model' % SERIES_LIMIT)

    def initial_guess(self):
        """The state (unknowns and rotations) of the unloaded continuous shape at the stations.

        Each joint takes its segment's Magnus exponent of u = a + b s (its twist part dropped
        when the joints are torsionally rigid), the stations chained from the guide.
        """
        a, b = self.design.a, self.design.b
        config = np.array([self.design.length, a[0], a[1], b[0], b[1]])
        w = magnus_exponent(config, self.s[:-1], self.h)
        if self.twist_stiffness is None:
            w[:, 2] = 0.0
        x = np.zeros(self.size + 9 * (self.k + 1))
        rot = np.empty((self.k + 1, 3, 3))
        rot[0] = np.eye(3)
        p = np.zeros(3)
        r = self.design.rolling_radius
        turns = exp_so3(w)
        for k in range(self.k):
            rot[k + 1] = rot[k] @ turns[k]
            p = p + self.h[k] / 2 * (rot[k][:, 2] + rot[k + 1][:, 2]) + r * (
                rot[k] @ np.array([w[k, 1], -w[k, 0], 0.0]))
            x[self.i_p[k + 1]] = p
        x[self.i_rot] = rot.reshape(-1, 9)
        fill = self.i_w >= 0
        x[self.i_w[fill]] = w[fill]
        interior = self.i_gamma[:, 1:self.k]
        x[interior] = np.broadcast_to(self.slopes[:, None, :], interior.shape)
        held = self.i_t >= 0
        x[self.i_t[held]] = self.unloaded_tensions()[held]
        return x

    def _result(self, x, iterations, loads):
        pos = np.zeros((self.k + 1, 3))
        pos[1:] = x[self.i_p[1:]]
        ext = np.append(x[:self.size], 0.0)
        tensions = np.zeros(self.r)
        tensions[self.held] = x[self.i_t[self.held]]
        delta = np.where(self.i_delta >= 0, ext[self.i_delta], 0.0)
        w = np.where(self.i_w >= 0, ext[self.i_w], 0.0)
        slide = float(x[self.i_e]) if self.i_e >= 0 else 0.0
        return SpatialDiskEquilibrium(self.s.copy(), pos, self._rotations(x).copy(), w,
                                      tensions, slide, delta, iterations, x.copy(),
                                      tuple(loads))

    # ------------------------------------------------------------------ tangent quantities
    def _point_map(self, state, s_values):
        """(6 n, size): unknowns to (displacement, world rotation) of backbone points at s."""
        rows = np.zeros((6 * len(s_values), self.size))
        rot = self._rotations(state.unknowns)
        for i, s in enumerate(s_values):
            station, lever = self._station_lever(s)
            if station == 0:
                continue
            r = rot[station]
            arm = lever * r[:, 2]
            hat = np.array([[0, -arm[2], arm[1]], [arm[2], 0, -arm[0]], [-arm[1], arm[0], 0]])
            # The world rotation of the station is R0 dphi; a point at lever moves by dp - arm x.
            rows[6 * i:6 * i + 3][:, self.i_p[station]] = np.eye(3)
            rows[6 * i:6 * i + 3][:, self.i_phi[station]] = -hat @ r
            rows[6 * i + 3:6 * i + 6][:, self.i_phi[station]] = r
        return rows

    def compliance(self, state, s_values, lu=None):
        """Tangent compliance (len(s), 6, 6) at arc lengths s [m/N, rad/N m, ...].

        In (x, y, z, rotation x, y, z) of dsbeam_base: entry [i, a, b] is the displacement (or
        rotation) a of point i per unit force (or moment) b at point i.
        """
        s_values = self._check_points(s_values)
        lu = lu or self.tangent(state)
        rows = self._point_map(state, s_values)
        full = rows @ lu.solve(rows.T.copy())
        return np.stack([full[6 * i:6 * i + 6, 6 * i:6 * i + 6] for i in range(len(s_values))])

    def tip_compliance(self, state, lu=None):
        """The 6x6 compliance of the distal disk (see :meth:`compliance`)."""
        return self.compliance(state, [self.design.length], lu)[0]

    def stiffness(self, state, s, direction, lu=None):
        """Tangent stiffness [N/m] at s along a direction (3,): force over displacement."""
        direction = np.asarray(direction, dtype=float)
        norm = np.linalg.norm(direction)
        if direction.shape != (3,) or not np.isfinite(norm) or norm == 0:
            raise KinematicsError('direction must be a non-zero 3-vector, got %r' % (direction,))
        direction = direction / norm
        moved = direction @ self.compliance(state, [s], lu)[0][:3, :3] @ direction
        return math.inf if moved <= 0 else 1.0 / moved

    def softest_modes(self, state, count=3, lu=None):
        """The softest lateral modes of the stations: [(stiffness N/m, shape (K, 2)), ...].

        Eigenvectors of the stations' lateral (x, y) compliance matrix; softest first.
        """
        lu = lu or self.tangent(state)
        rows = np.zeros((2 * self.k, self.size))
        rows[np.arange(2 * self.k), self.i_p[1:, :2].ravel()] = 1.0
        c = rows @ lu.solve(rows.T.copy())
        values, vectors = np.linalg.eigh((c + c.T) / 2)
        order = np.argsort(values)[::-1][:count]
        out = []
        for i in order:
            shape = vectors[:, i] * np.sign(vectors[np.argmax(np.abs(vectors[:, i])), i])
            out.append((1.0 / values[i] if values[i] > 0 else math.inf, shape.reshape(-1, 2)))
        return out

    def bay_buckling(self, state):
        """Buckling load factor of every bay (R, K): P_cr / compression (inf in tension)."""
        rot = state.rotations
        holes = np.concatenate([state.hole_offsets + self.offsets,
                                np.zeros((self.r, self.k + 1, 1))], axis=2)
        points = state.positions[None] + np.einsum('kij,rkj->rki', rot, holes)
        points[:, 0, :2] -= self.slopes * state.slide
        chord = np.linalg.norm(np.diff(points, axis=1), axis=2)
        return self._buckling_factors(chord, state.tensions)


def disk_model(design, loads=(), whole_motion=False):
    """The disk model a design (and its loads) needs: (model, why 3D or None).

    ``statics: planar`` or ``3d`` in the design chooses; ``auto`` takes the planar model (exact
    in its plane and cheaper) unless :func:`.disk_design.needs_3d` gives a reason (with
    ``whole_motion``, also the out-of-plane motion of a layout that is not mirror-symmetric).
    """
    reason = needs_3d(design, loads, whole_motion)
    if design.statics == 'planar' and reason:
        raise KinematicsError('statics: planar was asked for, but the planar model cannot take '
                              'this: %s' % reason)
    if reason:
        return SpatialDiskModel(design), reason
    return PlanarDiskModel(design), None


@functools.lru_cache(maxsize=8)
def _load_terms(count):
    return TermFunctions(load_function(), count)


__all__ = ['SpatialDiskEquilibrium', 'SpatialDiskModel', 'disk_model']
