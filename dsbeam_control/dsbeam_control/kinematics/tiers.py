"""Model tiers: named, resolution-tunable combinations of a rack map and a tip model.

Pick by need (the benchmark in ``benchmarks/kinematics_benchmark.py`` measures each):

==============  ==========================================  ==================================
tier            racks                                       tip
==============  ==========================================  ==================================
first_order     closed form, first order in u                planar closed form, 12 nodes
planar          exact, Gauss-Legendre (8 nodes)              planar closed form, 24 nodes
exact_3d        exact, Gauss-Legendre (8 nodes)              3D Magnus integration (48 steps)
disk_chain      straight chords between disk holes           disk-chain joint product
reference       exact, adaptive quadrature to 1e-13 m        3D adaptive DOP853 (rtol 1e-12)
==============  ==========================================  ==================================

Every tier method validates its configuration and refuses an invalid one.
"""

import dataclasses
import functools

import numpy as np

from . import disk_chain, racks, shape
from .configuration import (
    as_config_vector,
    check_configuration,
    configuration_problem,
    valid_mask,
)
from .differences import difference_jacobian, relative_steps
from .so3 import log_so3
from .validation import KinematicsError


def _pose_difference(a, b):
    """(position difference, rotation vector of R_a R_b^T) of two poses, (6,)."""
    return np.concatenate([a[0] - b[0], log_so3(a[1] @ b[1].T)])


def pose_jacobian_by_differences(pose, x, step=1e-7):
    """Central differences of a pose function (x -> (p, R)) as a (6, 5) spatial Jacobian."""
    return difference_jacobian(pose, x, relative_steps(x, step), subtract=_pose_difference)


@dataclasses.dataclass(frozen=True, eq=False)   # compared and hashed by identity (caches)
class Tier:
    """A model tier bound to its resolution. Methods take (geometry, x) with x of shape (5,).

    Attributes
    ----------
    name, description : str
    resolution : dict
        The knobs this tier was built with (``nodes``, ``steps``, ``tol``, ...).
    racks : RackMap
        Its rack map (kernels: what the estimator inverts for this tier).
    coarse : Tier or None
        A cheaper model of the same arm, near this one (the 3D tiers: eight Magnus steps, tip
        within 1e-4 m), for what only needs to be close: the table of cold IK starts. None
        when the tier is cheap itself.

    Every method validates its configuration and refuses an invalid one; ``tip_poses``
    evaluates a batch (vectorised where the tier has a batch kernel, the same poses as
    ``tip_pose`` one by one).
    """

    name: str
    description: str
    resolution: dict
    racks: racks.RackMap
    _tip: object = dataclasses.field(repr=False)
    _tip_jacobian: object = dataclasses.field(repr=False)
    _backbone: object = dataclasses.field(repr=False)
    _tip_and_jacobian: object = dataclasses.field(repr=False, default=None)
    coarse: object = dataclasses.field(repr=False, default=None)
    _tip_batch: object = dataclasses.field(repr=False, default=None)

    def _checked(self, geometry, x):
        x = as_config_vector(x)
        check_configuration(geometry, x)
        return x

    def rack_lengths(self, geometry, x):
        """Rack coordinates q(x), shape (6,) [m]."""
        return self.racks.lengths(geometry, self._checked(geometry, x))

    def rack_jacobian(self, geometry, x):
        """dq/dx, shape (6, 5)."""
        return self.racks.jacobian(geometry, self._checked(geometry, x))

    def tip_pose(self, geometry, x):
        """Tip position (3,) [m] and rotation (3, 3) in dsbeam_base."""
        return self._tip(geometry, self._checked(geometry, x))

    def tip_poses(self, geometry, xs):
        """Tip positions (N, 3) [m] and rotations (N, 3, 3) of configurations xs (N, 5)."""
        xs = np.asarray(xs, dtype=float)
        if xs.ndim != 2 or xs.shape[1] != 5:
            raise KinematicsError('configurations must have shape (N, 5), got %s'
                                  % (xs.shape,))
        bad = np.flatnonzero(~(np.all(np.isfinite(xs), axis=1) & valid_mask(geometry, xs)))
        if len(bad):
            raise KinematicsError('configuration %d of %d is invalid: %s' % (
                bad[0], len(xs), configuration_problem(geometry, xs[bad[0]])
                or 'non-finite values %s' % xs[bad[0]]))
        if self._tip_batch is not None:
            return self._tip_batch(geometry, xs)
        poses = [self._tip(geometry, x) for x in xs]
        return np.array([p for p, _ in poses]), np.array([r for _, r in poses])

    def tip_jacobian(self, geometry, x):
        """d(tip position, spatial tip rotation)/dx, shape (6, 5)."""
        return self._tip_jacobian(geometry, self._checked(geometry, x))

    def tip_pose_and_jacobian(self, geometry, x):
        """Tip position (3,), rotation (3, 3) and Jacobian (6, 5), sharing work where it can."""
        return self.tip_pose_and_jacobian_kernel(geometry, self._checked(geometry, x))

    def tip_pose_and_jacobian_kernel(self, geometry, x):
        """:meth:`tip_pose_and_jacobian` without the limit check (a solver's trial steps).

        ``x`` must be a finite float array (5,) with L > 0.
        """
        if self._tip_and_jacobian is not None:
            return self._tip_and_jacobian(geometry, x)
        return (*self._tip(geometry, x), self._tip_jacobian(geometry, x))

    def backbone(self, geometry, x, s):
        """Backbone positions (K, 3) and frames (K, 3, 3) at arc lengths s (K,) [m]."""
        x = self._checked(geometry, x)
        s = np.asarray(s, dtype=float)
        if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s < 0) or np.any(s > x[0]):
            raise KinematicsError('sample arc lengths must be a 1-D array of finite values in '
                                  '[0, L] = [0, %g] m, got %r' % (x[0], s))
        return self._backbone(geometry, x, s)


def is_planar(x):
    """Whether a and b are parallel (planar bending, straight included).

    The planar closed form is then exact.
    """
    return _parallel(float(x[1]), float(x[2]), float(x[3]), float(x[4]))


def tip_pose_streamed(x):
    """Tip pose of a checked configuration (5,) for a stream: to about 5e-7 m, cheaply.

    The planar closed form when a and b are parallel (exact), else Magnus integration with
    :func:`shape.shape_steps` steps; position (3,) [m], rotation (3, 3).
    """
    if is_planar(x):
        return shape.tip_pose_planar(x)
    return shape.tip_pose_3d(x, shape.shape_steps(x))


def _parallel(ax, ay, bx, by):
    """Whether (ax, ay) and (bx, by) are parallel; floats, or arrays element by element."""
    return abs(ax * by - ay * bx) <= 1e-13 * (abs(ax) + abs(ay)) * (abs(bx) + abs(by))


def _tip_3d(steps):
    # Planar configurations take the exact closed form; the rest the Magnus integration.
    def tip(g, x):
        return shape.tip_pose_planar(x) if is_planar(x) else shape.tip_pose_3d(x, steps)
    return tip


def _tip_and_jacobian_3d(steps):
    def both(g, x):
        p, rot, jac = shape.tip_pose_and_jacobian_3d(x, steps)
        if is_planar(x):
            p, rot = shape.tip_pose_planar(x)   # the same pose as _tip_3d gives
        return p, rot, jac
    return both


def _tip_batch_3d(steps):
    # As _tip_3d per configuration: the planar closed form for the planar ones.
    def tips(g, xs):
        positions, rotations = shape.tip_pose_3d(xs, steps)
        planar = _parallel(xs[:, 1], xs[:, 2], xs[:, 3], xs[:, 4])   # is_planar of each
        if planar.any():
            positions[planar], rotations[planar] = shape.tip_pose_planar(xs[planar])
        return positions, rotations
    return tips


def _planar_backbone(nodes):
    return lambda g, x, s: shape.backbone_planar(x, s, nodes)


def _disk_chain_backbone(geometry, x, s):
    # Samples between stations lie on the straight half-links of the chain.
    st, positions, rotations = disk_chain.backbone_disk_chain(geometry, x)
    k = np.clip(np.searchsorted(st, s, side='right') - 1, 0, len(st) - 2)
    h = st[k + 1] - st[k]
    off = s - st[k]
    first_half = off <= h / 2
    out_p = np.where(first_half[:, None],
                     positions[k] + rotations[k][:, :, 2] * off[:, None],
                     positions[k + 1] - rotations[k + 1][:, :, 2] * (st[k + 1] - s)[:, None])
    out_r = np.where(first_half[:, None, None], rotations[k], rotations[k + 1])
    at_end = s >= st[-1]
    out_p[at_end], out_r[at_end] = positions[-1], rotations[-1]
    return out_p, out_r


# ------------------------------------------------------------------------ the tier registry
# Each builder takes the resolution overrides (None: the tier's default) and returns a Tier.
def _first_order(nodes, steps, tol):
    n = nodes or 12
    return Tier('first_order', 'first-order closed-form racks; planar closed-form tip',
                {'nodes': n}, racks.first_order_map(),
                lambda g, x: shape.tip_pose_planar(x, n),
                lambda g, x: shape.tip_jacobian_planar(x, n),
                _planar_backbone(n), _tip_batch=lambda g, xs: shape.tip_pose_planar(xs, n))


def _planar(nodes, steps, tol):
    n = nodes or racks.DEFAULT_NODES
    return Tier('planar', 'exact racks (Gauss-Legendre); planar closed-form tip (exact when a '
                'and b are parallel)', {'nodes': n}, racks.exact_map(n),
                lambda g, x: shape.tip_pose_planar(x),
                lambda g, x: shape.tip_jacobian_planar(x),
                _planar_backbone(shape.DEFAULT_PLANAR_NODES),
                _tip_batch=lambda g, xs: shape.tip_pose_planar(xs))


def _exact_3d(nodes, steps, tol):
    n = nodes or racks.DEFAULT_NODES
    k = steps or shape.DEFAULT_STEPS
    return Tier('exact_3d', 'exact racks (Gauss-Legendre); 3D Magnus integration of the tip (the '
                'exact planar closed form when a and b are parallel)',
                {'nodes': n, 'steps': k}, racks.exact_map(n),
                _tip_3d(k),
                lambda g, x: shape.tip_jacobian_3d(x, k),
                lambda g, x, s: shape.backbone_3d(x, s, k),
                _tip_and_jacobian_3d(k), _coarse_3d(nodes, k), _tip_batch_3d(k))


_COARSE_STEPS = 8


def _coarse_3d(nodes, steps):
    """The exact_3d tier at eight Magnus steps, or None when ``steps`` is no finer than that."""
    if steps is not None and steps <= _COARSE_STEPS:
        return None
    return make_tier('exact_3d', nodes, _COARSE_STEPS)


def _disk_chain(nodes, steps, tol):
    return Tier('disk_chain', 'disk chain: straight rack chords between disk holes, joint '
                'product tip (the hardware discretisation)', {'disk_pitch': 'geometry'},
                disk_chain.disk_chain_map(),
                disk_chain.tip_pose_disk_chain,
                lambda g, x: pose_jacobian_by_differences(
                    lambda xx: disk_chain.tip_pose_disk_chain(g, xx), x),
                _disk_chain_backbone, coarse=_coarse_3d(None, None))


def _reference(nodes, steps, tol):
    t = tol or 1e-13
    return Tier('reference', 'tight reference: adaptive rack quadrature, adaptive 3D ODE tip',
                {'tol': t, 'rtol': 1e-12}, racks.adaptive_map(t),
                lambda g, x: shape.tip_pose_3d_adaptive(x, 1e-12),
                lambda g, x: shape.tip_jacobian_3d(x, 400),
                lambda g, x, s: shape.backbone_3d(x, s, 2000), coarse=_coarse_3d(None, None))


TIERS = {'first_order': _first_order, 'planar': _planar, 'exact_3d': _exact_3d,
         'disk_chain': _disk_chain, 'reference': _reference}
TIER_NAMES = tuple(TIERS)
DEFAULT_TIER = 'exact_3d'


@functools.lru_cache(maxsize=128)
def make_tier(name, nodes=None, steps=None, tol=None):
    """Build tier ``name`` with an optional resolution override.

    The one registry of model tiers (:data:`TIERS`): the controller, the simulator, the CLI,
    inverse kinematics and the estimator take their models from here.

    Parameters
    ----------
    name : str
        One of :data:`TIER_NAMES`.
    nodes : int, optional
        Gauss-Legendre nodes (rack integrals for ``planar``/``exact_3d``; tip quadrature for
        ``first_order``).
    steps : int, optional
        Magnus steps of ``exact_3d``.
    tol : float, optional
        Rack quadrature tolerance [m] of ``reference``.
    """
    builder = TIERS.get(name) if isinstance(name, str) else None
    if builder is None:
        raise KinematicsError('unknown tier %r; the tiers are: %s' % (name, ', '.join(TIER_NAMES)))
    return builder(nodes, steps, tol)


def describe_tiers():
    """Return ``[(name, description), ...]`` for every tier."""
    return [(n, make_tier(n).description) for n in TIER_NAMES]
