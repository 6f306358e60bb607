"""Six rack positions to the configuration (L, a, b), the consistency residual and sensitivity.

Six racks carry five kinematic degrees of freedom (L, U, V) plus one consistency condition
(model.md section 4), so q -> x is an overdetermined problem. The choice made here:

- **Equal-weight least squares in rack space.** Every rack is measured by the same kind of
  encoder, so the configuration returned is the one whose exact rack set is nearest (Euclidean,
  metres) to the measured one. The 6x5 Jacobian has full column rank but badly scaled columns
  (V is seen only through the small convergent slope |d'|): each Gauss-Newton step is solved
  by SVD of the column-scaled Jacobian, never by the normal equations.
- **The residual is reported, never hidden.** What is left, q - q(x*), is orthogonal to the
  Jacobian's range: it lies along the left null vector n (the consistency direction). Its signed
  length n . (q - q(x*)) is the consistency residual [m]; zero for a consistent rack set.
- **Start** from the closed first-order inverse (L = mean of the parallel racks exactly, U from
  their differences, V from the convergent racks), then Gauss-Newton on the exact tier.
"""

import dataclasses
import math

import numpy as np

from .configuration import (
    check_configuration,
    configuration_from_integrals,
    configuration_problem,
    cross2,
    min_fold_margin,
)
from .racks import DEFAULT_NODES, RackMap, exact_jacobian, exact_map
from .tiers import make_tier
from .validation import ConfigurationError, KinematicsError, finite_array

_COLUMN_SCALE_LENGTH = 0.1  # [m]: puts L, a, b on comparable scales for the SVD solve
COLUMN_SCALE = np.array([1.0, 1 / _COLUMN_SCALE_LENGTH, 1 / _COLUMN_SCALE_LENGTH,
                         1 / _COLUMN_SCALE_LENGTH ** 2, 1 / _COLUMN_SCALE_LENGTH ** 2])
COLUMN_SCALE.setflags(write=False)


@dataclasses.dataclass(frozen=True)
class RackEstimate:
    """Result of :func:`configuration_from_racks`.

    Attributes
    ----------
    x : ndarray, shape (5,)
        The configuration [L, ax, ay, bx, by].
    residual : float
        Signed consistency residual along the consistency direction [m].
    residual_vector : ndarray, shape (6,)
        q_measured - q(x) [m].
    consistency_direction : ndarray, shape (6,)
        Unit left null vector of dq/dx at x.
    iterations : int
    """

    x: np.ndarray
    residual: float
    residual_vector: np.ndarray
    consistency_direction: np.ndarray
    iterations: int


def first_order_inverse(geometry, racks):
    """Closed-form inverse of the first-order rack map (exact in L and U), shape (5,)."""
    parallel = geometry.parallel_offsets
    length = racks[:3].mean()
    # l_pi - L = U x P_i = Py Ux - Px Uy; the three rows sum to zero (sum P = 0): rank 2.
    perp_p = np.stack([parallel[:, 1], -parallel[:, 0]], axis=1)
    u_int = np.linalg.lstsq(perp_p, racks[:3] - length, rcond=None)[0]
    d0 = geometry.rack_offsets_at_guide(length)[3:]
    e = geometry.convergent_slopes
    c = np.sqrt(1 + np.sum(e ** 2, axis=1))
    rhs = c * racks[3:] - length * c ** 2 - cross2(u_int, d0)
    perp_e = np.stack([e[:, 1], -e[:, 0]], axis=1)
    v_int = np.linalg.lstsq(perp_e, rhs, rcond=None)[0]
    return configuration_from_integrals(length, u_int, v_int)


def resolve_rack_map(rack_map, nodes=DEFAULT_NODES):
    """The rack map to invert: a RackMap, a model tier (or its name), or None (exact, ``nodes``).

    The tiers' registry (:func:`~.tiers.make_tier`) is the one source of rack maps.
    """
    if rack_map is None:
        return exact_map(nodes)
    if isinstance(rack_map, RackMap):
        return rack_map
    if isinstance(rack_map, str):
        return make_tier(rack_map).racks
    racks = getattr(rack_map, 'racks', None)
    if isinstance(racks, RackMap):
        return racks
    raise KinematicsError('rack_map must be a RackMap, a model tier or a tier name, got %r'
                          % (rack_map,))


def _inside_formula_domain(geometry, x):
    """Whether the rack formula applies (L > 0, no rack folds); cheap sufficient test first."""
    length, ax, ay, bx, by = x.tolist()
    if length <= 0:
        return False
    peak = max(math.hypot(ax, ay), math.hypot(ax + bx * length, ay + by * length))
    if geometry.rack_circumradius * peak < 1.0:
        return True  # w >= 1 - rho |u| > 0 on every rack
    return bool(min_fold_margin(geometry, x) > 0)


def _solve_scaled(jac, rhs):
    if not (np.all(np.isfinite(jac)) and np.all(np.isfinite(rhs))):
        # LAPACK may loop without end on non-finite input: refuse before calling it.
        raise KinematicsError('the rack solve met a non-finite value (the input is outside '
                              'the model\'s range)')
    step, *_ = np.linalg.lstsq(jac * COLUMN_SCALE, rhs, rcond=None)
    return step * COLUMN_SCALE


def consistency_direction(jac):
    """Return the unit left null vector of a (6, 5) Jacobian (convergent sum >= 0)."""
    u, _, _ = np.linalg.svd(jac, full_matrices=True)
    return _signed_direction(u[:, -1])


def _signed_direction(n):
    return n if n[3:].sum() >= 0 else -n


def inverse_and_direction(jac, scale=None):
    """The least-squares inverse (5, 6) of a (6, 5) Jacobian and its consistency direction (6,).

    One SVD for both (a stream's Jacobian refresh needs both: two decompositions cost twice):
    the inverse is ``np.linalg.pinv(jac * scale) * scale[:, None]`` (singular values under 1e-15
    of the largest dropped, as ``pinv`` drops them; ``scale`` (5,) puts the columns on
    comparable scales, :data:`COLUMN_SCALE`; None: unscaled), the direction that of
    :func:`consistency_direction` (scaling columns keeps their span, so the left null vector).
    """
    scaled = jac if scale is None else jac * scale
    u, s, vt = np.linalg.svd(scaled, full_matrices=True)
    keep = s > 1e-15 * s[0]
    inverse = (vt[keep].T / s[keep]) @ u[:, :len(s)][:, keep].T
    if scale is not None:
        inverse = inverse * scale[:, None]
    return inverse, _signed_direction(u[:, -1])


def configuration_from_racks(geometry, racks, rack_map=None, nodes=DEFAULT_NODES,
                             tol=1e-13, max_iterations=20, validate=True, initial=None):
    """Estimate the configuration from six rack positions (least squares in rack space).

    Parameters
    ----------
    geometry : ArmGeometry
    racks : array_like, shape (6,)
        Rack coordinates q [m], order p0, p1, p2, c0, c1, c2.
    rack_map : RackMap, Tier or str, optional
        Rack map to invert: a model tier's (by tier or name, e.g. ``'first_order'``,
        ``'disk_chain'``), or by default the exact map with ``nodes`` Gauss-Legendre nodes.
    tol : float
        Stop when the Gauss-Newton step changes no rack length by more than ``tol`` [m].
    validate : bool
        Refuse (ConfigurationError) an estimate outside the arm's limits.
    initial : array_like (5,), optional
        Warm start (e.g. the previous estimate of a stream); default: the closed first-order
        inverse.

    Raises
    ------
    ConfigurationError
        A rack outside :meth:`ArmGeometry.rack_position_bounds`, L <= 0, or (with
        ``validate``) an estimate outside the arm's limits.
    KinematicsError
        Non-finite or wrongly shaped input, an unknown rack map.

    Returns
    -------
    RackEstimate
    """
    q = finite_array('racks', racks, (6,))
    rack_map = resolve_rack_map(rack_map, nodes)
    forward, jacobian = rack_map.lengths, rack_map.jacobian
    low, high = geometry.rack_position_bounds()
    outside = np.flatnonzero((q < low) | (q > high))
    if outside.size:
        i = int(outside[0])
        raise ConfigurationError('rack %d position %.6g m is outside the range any rack of this '
                                 'arm can take, [%.6g, %.6g] m' % (i, q[i], low, high))
    if q[:3].mean() <= 0:
        raise ConfigurationError('racks give an exposed length L = mean(parallel racks) = %.6g m;'
                                 ' it must be positive' % q[:3].mean())
    x = first_order_inverse(geometry, q) if initial is None else finite_array(
        'initial configuration', initial, (5,)).copy()
    iterations = max_iterations
    residual = q - forward(geometry, x)
    for it in range(iterations):
        jac = jacobian(geometry, x)
        step = _solve_scaled(jac, residual)
        if np.max(np.abs(jac @ step)) < tol:
            # Converged: this last step moves no rack by more than tol; take it and stop.
            x = x + step
            residual = q - forward(geometry, x)
            iterations = it + 1
            break
        # Backtracking: near folding the first-order start is poor and a full step can leave
        # the rack formula's domain (w <= 0) or overshoot; halve until the residual drops.
        fraction = 1.0
        while fraction > 1e-6:
            x_new = x + fraction * step
            if _inside_formula_domain(geometry, x_new):
                residual_new = q - forward(geometry, x_new)
                if residual_new @ residual_new <= residual @ residual:
                    break
            fraction /= 2
        else:
            iterations = it
            break  # no descent left: the least-squares minimum within the formula's domain
        x, residual = x_new, residual_new
    if validate:
        problem = configuration_problem(geometry, x)
        if problem:
            raise ConfigurationError('rack set %s m is outside the arm: %s'
                                     % (np.array2string(q, precision=6), problem))
    # The last Jacobian was taken one (converged, negligible) step before x.
    n = consistency_direction(jac if iterations else jacobian(geometry, x))
    return RackEstimate(x, float(n @ residual), residual, n, iterations)


def encoder_sensitivity(geometry, x, tip_jacobian, nodes=DEFAULT_NODES):
    """Tip error caused by one encoder count on each rack.

    Parameters
    ----------
    geometry : ArmGeometry
    x : ndarray, shape (5,)
    tip_jacobian : ndarray, shape (6, 5)
        d(tip position, tip rotation vector)/dx of the tier in use.

    Returns
    -------
    position : ndarray, shape (6,)
        Tip position change per count on each rack [m].
    angle : ndarray, shape (6,)
        Tip rotation per count on each rack [rad].
    """
    check_configuration(geometry, x)
    jac = exact_jacobian(geometry, x, nodes)
    dx_dq = np.linalg.pinv(jac)                      # least-squares inverse, (5, 6)
    per_count = tip_jacobian @ dx_dq * geometry.encoder_step
    return np.linalg.norm(per_count[:3], axis=0), np.linalg.norm(per_count[3:], axis=0)
