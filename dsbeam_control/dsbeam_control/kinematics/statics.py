"""Loaded statics of the arm (model.md section 8): point loads and gravity, three rack models.

Equilibrium of the backbone (bending stiffness EI, straight when stress-free) at every s:

    EI u(s) = -sum_j T_j D_j(s) + m_ext(s),   D_j(s) = (d_jy(s), -d_jx(s)),

with T_j > 0 a rack tension (the sign follows from the rack length l_j, whose first-order
derivative with respect to u(s) is D_j(s): a tensioned rack shortens) and m_ext(s) the body-frame
moment about the section at s of every external force beyond s. The offsets d_j are linear in s,
so the rack part is a linear curvature profile a + b s (model.md section 5) and

    u(s) = a + b s + m_ext(s) / EI.

Rack models:

- ``rigid``: the racks keep their held lengths. (L, a, b) is the least-squares solution of the six
  exact rack lengths, as in :func:`configuration_from_racks`; with zero load it *is* that
  configuration. What no shape can meet is reported as rack strain. Tensions follow from (a, b)
  as the minimum-norm set that also balances the axial load (the parallel-against-convergent
  pretension is statically indeterminate here and set to zero).
- ``elastic``: l_j(shape) = q_j (1 + T_j / (E_r A_r)); unknowns L, a, b and the two pretensions
  (uniform parallel, uniform convergent: they bend nothing), closed by the six rack equations
  and the axial balance sum_j T_j / c_j = F_z (the backbone slides freely in the guide).
- ``free``: no rack force; a cantilever of the same EI clamped at the guide whose stress-free
  shape is the given configuration: u(s) = u0(s) + m_ext(s) / EI.

m_ext depends on the deformed shape (large deflections), so the solver alternates: integrate the
shape, recompute m_ext, re-solve the rack conditions, with under-relaxation, until the tip moves
less than ``tol``. A load too large to converge, or one that drives the shape past the bend or
fold limits, is refused with :class:`StaticsError`; nothing returned is ever NaN.
"""

import dataclasses

import numpy as np

from .configuration import as_config_vector, check_configuration
from .contact import solve_with_contact
from .differences import difference_jacobian
from .estimation import configuration_from_racks
from .loads import PointLoad, StaticsError, parse_loads
from .racks import ProfileRacks, exact_lengths
from .shape import integrate_profile
from .validation import KinematicsError, finite_array

RACKS_MODELS = ('rigid', 'elastic', 'free')


@dataclasses.dataclass(frozen=True)
class StaticsResult:
    """Solution of :func:`solve_statics`.

    Attributes
    ----------
    s : ndarray, shape (G,)
        Grid arc lengths [m] (load points included).
    u : ndarray, shape (G, 2)
        Curvature at the grid [1/m].
    positions : ndarray, shape (G, 3); rotations : ndarray, shape (G, 3, 3)
        Backbone poses at the grid, dsbeam_base.
    linear_part : ndarray, shape (5,)
        (L, a, b) of the rack-produced linear profile (the stress-free shape for ``free``).
    tensions : ndarray, shape (6,)
        Rack tensions [N] (zero for ``free``).
    rack_lengths : ndarray, shape (6,)
        Rack lengths of the solved shape [m].
    rack_strain : ndarray, shape (6,)
        (rack length - held length) / held length: elastic strain, or for ``rigid`` what no
        shape can meet (the broken consistency condition) [1].
    iterations : int
    racks_model : str
    """

    s: np.ndarray
    u: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray
    linear_part: np.ndarray
    tensions: np.ndarray
    rack_lengths: np.ndarray
    rack_strain: np.ndarray
    iterations: int
    racks_model: str
    external_curvature: np.ndarray = None   # m_ext / EI at the grid (G, 2): a warm start
    unknowns: np.ndarray = None             # the solver's unknowns: a warm start
    contact_forces: tuple = ()              # contact force magnitude per obstacle [N]
    contact_points: tuple = ()              # per obstacle (arc length [m], normal (3,))
    contact_slopes: tuple = ()              # per obstacle d(depth)/d(force) [m/N] or None
    contact_before: tuple = ()              # the warm start's (arc length, normal, force)

    @property
    def tip_position(self):
        """Tip position [m], shape (3,)."""
        return self.positions[-1]

    @property
    def tip_rotation(self):
        """Tip rotation, shape (3, 3)."""
        return self.rotations[-1]

    def sample(self, s):
        """Backbone positions at arc lengths ``s`` (K,), by linear interpolation; (K, 3) [m]."""
        s = np.asarray(s, dtype=float)
        return np.stack([np.interp(s, self.s, self.positions[:, k]) for k in range(3)], axis=1)

    def sample_frames(self, s):
        """Backbone frames at arc lengths ``s`` (K,): those of the nearest grid node (K, 3, 3)."""
        index = np.clip(np.searchsorted(self.s, np.asarray(s, dtype=float)), 0, len(self.s) - 1)
        return self.rotations[index]


# ------------------------------------------------------------------------------ shape pieces
def _grid(length, steps, loads):
    base = np.linspace(0.0, length, steps + 1)
    extra = [ld.s for ld in loads if 0.0 < ld.s < length]
    return np.unique(np.concatenate([base, extra])) if extra else base


def external_moment(s, positions, rotations, loads, distributed=None):
    """Body-frame bending moment m_ext at the grid nodes from point and distributed loads.

    Parameters
    ----------
    loads : list of PointLoad
    distributed : ndarray (3,) or None
        A uniform force per unit length [N/m] in dsbeam_base (gravity times mass per length).

    Returns
    -------
    ndarray, shape (G, 2) [N m]
    """
    moment = np.zeros((len(s), 3))
    for load in loads:
        r_load = np.array([np.interp(load.s, s, positions[:, k]) for k in range(3)])
        beyond = s < load.s
        moment[beyond] += np.cross(r_load - positions[beyond], load.force)
    if distributed is not None and np.any(distributed):
        # int_s^L (r(sigma) - r(s)) x w dsigma = (R1(s) - (L - s) r(s)) x w, R1 = int_s^L r.
        seg = np.diff(s)[:, None] * (positions[1:] + positions[:-1]) / 2
        tail = np.concatenate([np.cumsum(seg[::-1], axis=0)[::-1], np.zeros((1, 3))])
        moment += np.cross(tail - (s[-1] - s)[:, None] * positions, distributed)
    return np.einsum('gji,gj->gi', rotations, moment)[:, :2]


# ------------------------------------------------------------------------------- the solver
def tension_map(geometry, length):
    """The (6, 5) map from (EI a, EI b, axial load) to the minimum-norm rack tensions at L.

    a = -(1/EI) sum T_j perp(d_j(0)), b = -(1/EI) sum T_j perp(e_j) with perp(d) = (dy, -dx),
    and sum_j T_j / c_j = axial load: five equations in six tensions, solved for the smallest
    (the pseudo-inverse; the parallel-against-convergent pretension is left at zero).
    """
    d0 = geometry.rack_offsets_at_guide(length)
    e = geometry.rack_slopes()
    rows = np.vstack([np.stack([d0[:, 1], -d0[:, 0]]), np.stack([e[:, 1], -e[:, 0]])])  # (4, 6)
    stretch = np.concatenate([np.ones(3), geometry.convergent_stretch])
    return np.linalg.pinv(np.vstack([rows, 1 / stretch]))


def _tensions_from_linear(geometry, x, axial_load, tensions_of=None):
    """Return minimum-norm rack tensions (6,) [N] for the linear profile (a, b) of x.

    They also balance the axial load. ``tensions_of``: :func:`tension_map` at x's length, when
    the caller has it.
    """
    if tensions_of is None:
        tensions_of = tension_map(geometry, x[0])
    return tensions_of @ np.concatenate([-geometry.ei * x[1:5], [axial_load]])


def solve_statics(geometry, racks=None, configuration=None, loads=(), racks_model='rigid',
                  distributed=None, contact=None, steps=64, tol=1e-9, max_iterations=300,
                  relaxation=1.0, initial=None, unloaded=None, contact_tol=1e-7):
    """Solve the loaded shape of the arm with held racks (or without racks).

    Parameters
    ----------
    geometry : ArmGeometry
    racks : array_like (6,), optional
        Held rack lengths [m]; give these or ``configuration``.
    configuration : Configuration or array_like (5,), optional
        The unloaded configuration whose rack lengths are held (``rigid``/``elastic``) or the
        stress-free shape (``free``).
    loads : sequence of PointLoad or {"s": s, "force": [fx, fy, fz]}
        Point loads in dsbeam_base [N] at arc lengths s in [0, L] [m].
    racks_model : {'rigid', 'elastic', 'free'}
    distributed : array_like (3,), optional
        Uniform load per length [N/m] in dsbeam_base (e.g. gravity times mass per length).
    contact : PointContact, optional
        Obstacles in contact (see :mod:`.contact`): their reaction forces are solved for.
    initial : StaticsResult, optional
        A previous solution of the same rack model to start from (a stream of solves): its
        shape, and with ``contact`` its contact forces and points.
    unloaded : array_like (5,), optional
        With ``racks``: their unloaded configuration when the caller already has it (from
        :func:`configuration_from_racks`), saving that solve.
    steps : int
        Grid steps along the arm (load points are added as nodes).
    tol : float
        Convergence on the tip position between iterations [m].
    contact_tol : float
        Allowed penetration (and gap while pressing) of each contact at convergence [m].

    Returns
    -------
    StaticsResult

    Raises
    ------
    KinematicsError
        For bad input; :class:`StaticsError` when there is no converged valid solution.
    """
    if racks_model not in RACKS_MODELS:
        raise KinematicsError('racks_model must be one of %s, got %r'
                              % (', '.join(RACKS_MODELS), racks_model))
    if (racks is None) == (configuration is None):
        raise KinematicsError('give exactly one of racks (6 lengths) or configuration (L, a, b)')
    if isinstance(steps, bool) or not isinstance(steps, int) or not 4 <= steps <= 4096:
        raise KinematicsError('steps must be an integer in [4, 4096], got %r' % (steps,))
    q, x0 = _held_racks(geometry, racks, configuration, unloaded, initial)
    distributed = (np.zeros(3) if distributed is None
                   else finite_array('distributed load', distributed, (3,)))
    loads = parse_loads(loads, x0[0])
    axial_load = sum(ld.force[2] for ld in loads) + distributed[2] * x0[0]
    model = {'rigid': _RigidRacks, 'elastic': _ElasticRacks, 'free': _FreeCantilever}[racks_model]
    if contact is None:
        return model(geometry, q, x0, loads, distributed, steps, axial_load).solve(
            tol, max_iterations, relaxation, initial)
    warm = [initial]

    def solve(extra):
        # Each solve of the contact iteration starts from the previous one.
        extra_axial = sum(ld.force[2] for ld in extra)
        warm[0] = model(geometry, q, x0, loads + extra, distributed, steps,
                        axial_load + extra_axial).solve(tol, max_iterations, relaxation, warm[0])
        return warm[0]
    try:
        return solve_with_contact(solve, contact, tol=contact_tol, warm=initial)
    except StaticsError:
        if initial is None or not initial.contact_forces:
            raise
        # The previous contact state can mislead when the contact point jumps (a wide patch
        # whose deepest point changes side): start the contact from zero once more.
        return solve_with_contact(solve, contact, tol=contact_tol)


def _held_racks(geometry, racks, configuration, unloaded, initial):
    """The held rack lengths q (6,) and their unloaded configuration x0 (5,)."""
    if configuration is not None:
        x0 = as_config_vector(configuration)
        check_configuration(geometry, x0)
        return exact_lengths(geometry, x0, 16), x0
    q = finite_array('racks', racks, (6,))
    if unloaded is not None:
        return q, as_config_vector(unloaded)
    start = initial.linear_part[:5] if initial is not None else None
    return q, configuration_from_racks(geometry, q, nodes=16, initial=start).x


class _Problem:
    """Shared alternation: shape -> external moment -> rack conditions -> shape."""

    name = ''

    def __init__(self, geometry, q, x0, loads, distributed, steps, axial_load):
        self.geometry, self.q, self.x0 = geometry, q, x0
        self.loads, self.distributed, self.steps = loads, distributed, steps
        self.axial_load = axial_load
        self.ei = geometry.ei
        self._grid = None       # the ProfileRacks of the last grid and length
        self._chord = None      # (grid, Jacobian, its scaled inverse) of the rigid racks' steps

    def racks(self, s, u, length, jacobian=False):
        """Rack lengths on grid s (the grid's constant parts cached while it stays)."""
        grid = self._grid
        if grid is None or not grid.matches(s, length):
            grid = self._grid = ProfileRacks(self.geometry, s, length)
        return grid.lengths(u, jacobian)

    def profile(self, p, s, mu):
        """Curvature at the grid for unknowns p and the external-moment curvature mu."""
        x = self.linear_part(p)
        return x[1:3] + np.outer(s, x[3:5]) + mu

    def solve(self, tol, max_iterations, relaxation, initial=None):
        """Alternate shape, external moment and rack conditions until the tip settles."""
        warm = initial is not None and initial.racks_model == self.name and (
            initial.unknowns is not None)
        p = initial.unknowns.copy() if warm else self.initial()
        length = self.linear_part(p)[0]
        s = _grid(length, self.steps, self.loads)
        mu = (np.stack([np.interp(s, initial.s, initial.external_curvature[:, k])
                        for k in range(2)], axis=1) if warm else np.zeros((len(s), 2)))
        tip = None
        previous_gap = np.inf
        moved = np.inf
        mu_prev = step = None
        for iteration in range(1, max_iterations + 1):  # noqa: B007 - reported below
            try:
                p_new = self.solve_racks(p, s, mu)
                self.check_bend(self.profile(p_new, s, mu))
            except StaticsError:
                if mu_prev is None or relaxation <= 0.05:
                    raise
                # The last update overshot into an invalid shape: retry it at half the step.
                relaxation = max(relaxation / 2, 0.05)
                mu = mu_prev + relaxation * step
                continue
            p = p_new
            length = self.linear_part(p)[0]
            if length != s[-1]:
                s_new = _grid(length, self.steps, self.loads)
                mu = np.stack([np.interp(s_new, s, mu[:, k]) for k in range(2)], axis=1)
                s = s_new
            u = self.profile(p, s, mu)
            positions, rotations = integrate_profile(s, u)
            target = external_moment(s, positions, rotations, self.loads,
                                     self.distributed) / self.ei
            moved = np.inf if tip is None else np.linalg.norm(positions[-1] - tip)
            tip = positions[-1]
            gap = np.max(np.abs(target - mu))
            if moved < tol and gap * length ** 2 < 1e3 * tol:
                break
            # Fixed point on the external moment, damped whenever it stops contracting.
            if gap > previous_gap:
                relaxation = max(relaxation / 2, 0.05)
            previous_gap = gap
            mu_prev, step = mu, target - mu
            mu = mu + relaxation * step
        else:
            raise StaticsError('the statics did not converge in %d iterations (tip still moving '
                               'by %.3g m): the load is too large for this solver'
                               % (max_iterations, moved))
        lengths = self.racks(s, u, length)
        x = self.linear_part(p)
        return StaticsResult(s, u, positions, rotations, x, self.tensions(p),
                             lengths, (lengths - self.q) / self.q, iteration, self.name,
                             mu, p.copy())

    def check_bend(self, u):
        ratio = self.geometry.rack_circumradius * np.max(np.hypot(u[:, 0], u[:, 1]))
        if self.name == 'free':
            return  # a plain cantilever has no racks to fold or limit it
        if ratio > self.geometry.bend_limit * (1 + 1e-9):
            raise StaticsError('the load bends the arm past its limit: rho |u| reaches %.4g '
                               '(limit %g); reduce the load' % (ratio, self.geometry.bend_limit))
        if ratio >= 1.0:
            raise StaticsError('the load folds the arm (rho |u| = %.4g >= 1); reduce the load'
                               % ratio)


class _RigidRacks(_Problem):
    """Held rack lengths. L = mean of the parallel racks, exact for any shape (model.md 4)."""

    name = 'rigid'

    def initial(self):
        return self.x0.copy()

    def linear_part(self, p):
        return p

    def solve_racks(self, p, s, mu, iterations=20):
        # Gauss-Newton on (a, b) for equal-weight least squares of the six held lengths, with
        # mu held. A chord method: the analytic Jacobian is taken at the first call on a grid
        # and kept for the later steps and outer iterations on it ((a, b) and mu change
        # little there), so most steps cost the lengths alone.
        p = p.copy()
        p[0] = self.q[:3].mean()
        scale = np.array([10.0, 10.0, 100.0, 100.0])
        u = self.profile(p, s, mu)
        chord = self._chord
        if chord is None or chord[0] is not s:
            lengths, jac = self.racks(s, u, p[0], True)
            chord = self._chord = (s, jac, np.linalg.pinv(jac / scale) / scale[:, None])
        else:
            lengths = self.racks(s, u, p[0])
        _, jac, solve = chord
        for _ in range(iterations):
            step = solve @ (self.q - lengths)
            p[1:] += step
            if np.max(np.abs(jac @ step)) < 1e-13:   # [m], far below the outer tolerance
                break
            lengths = self.racks(s, self.profile(p, s, mu), p[0])
        return p

    def tensions(self, p):
        return _tensions_from_linear(self.geometry, p, self.axial_load)


class _ElasticRacks(_RigidRacks):
    """Elastic racks, held at the lengths of the unloaded state.

    The racks' unstretched lengths are q / (1 + T0 / EA) with T0 the unloaded tensions, so zero
    load gives back the unloaded configuration.
    """

    name = 'elastic'

    def __init__(self, *args):
        super().__init__(*args)
        ea = self.geometry.rack_youngs_modulus * self.geometry.rack_area
        unloaded = _tensions_from_linear(self.geometry, self.x0, 0.0)
        self.q = self.q / (1 + unloaded / ea)

    def initial(self):
        return np.concatenate([self.x0, [0.0, 0.0]])

    def linear_part(self, p):
        return p[:5]

    def tensions(self, p, tensions_of=None):
        base = _tensions_from_linear(self.geometry, p[:5], self.axial_load, tensions_of)
        return base + p[5] * np.array([1, 1, 1, 0, 0, 0]) + p[6] * np.array([0, 0, 0, 1, 1, 1])

    def solve_racks(self, p, s_prev, mu_prev, iterations=30):
        ea = self.geometry.rack_youngs_modulus * self.geometry.rack_area
        stretch = np.concatenate([np.ones(3), self.geometry.convergent_stretch])
        at_length = {}    # L -> its grid, moment samples, rack grid and tension map

        def grid_at(length):
            # Of the Jacobian's columns only L's moves the grid: the others share their base's.
            if length not in at_length:
                s = _grid(length, self.steps, self.loads)
                mu = np.stack([np.interp(s, s_prev, mu_prev[:, k]) for k in range(2)], axis=1)
                at_length[length] = (s, mu, ProfileRacks(self.geometry, s, length),
                                     tension_map(self.geometry, length))
            return at_length[length]

        def residual(pp):
            s, mu, racks, tensions_of = grid_at(pp[0])
            lengths = racks.lengths(self.profile(pp, s, mu))
            t = self.tensions(pp, tensions_of)
            # Held lengths stretch with tension; the pretensions must keep the axial balance.
            return np.concatenate([self.q * (1 + t / ea) - lengths,
                                   [(np.sum(t / stretch) - self.axial_load) / ea]])
        scale = np.array([1.0, 10, 10, 100, 100, 1e-3, 1e-3])
        r = residual(p)
        for _ in range(iterations):
            # Forward differences from r (one residual per unknown, not two).
            jac = difference_jacobian(residual, p, 1e-7 / scale, base=r)
            step = np.linalg.lstsq(-jac * (1 / scale), r, rcond=None)[0] / scale
            p = p + step
            r = residual(p)
            if np.max(np.abs(r)) < 1e-15:
                break
        return p


class _FreeCantilever(_Problem):
    name = 'free'

    def initial(self):
        return self.x0.copy()

    def linear_part(self, p):
        return p

    def solve_racks(self, p, s_prev, mu_prev):
        return p

    def tensions(self, p):
        return np.zeros(6)


def stiffness(geometry, configuration, s_load, direction, racks_model, force=1e-3):
    """Linear stiffness [N/m] at arc length ``s_load`` along ``direction`` (dsbeam_base).

    A small force along the direction; the displacement of the loaded point along it.
    """
    direction = np.asarray(direction, dtype=float)
    direction = direction / np.linalg.norm(direction)
    unloaded = solve_statics(geometry, configuration=configuration, racks_model=racks_model)
    loaded = solve_statics(geometry, configuration=configuration, racks_model=racks_model,
                           loads=[PointLoad(s_load, force * direction)])
    moved = (loaded.sample([s_load])[0] - unloaded.sample([s_load])[0]) @ direction
    if moved <= 0:
        return np.inf
    return force / moved


__all__ = ['PointLoad', 'RACKS_MODELS', 'StaticsError', 'StaticsResult',
           'external_moment', 'parse_loads', 'solve_statics', 'stiffness']
