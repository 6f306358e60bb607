"""Rigid convex obstacles for contact: one type per kind, registered in one place.

Each obstacle type knows

- its scene fields (:attr:`Obstacle.FIELDS`: name and kind of each YAML key),
- its geometry: the signed distance of points to it with the outward normal, and its support
  function h(n) = max over the obstacle of k . n (a held contact normal's depth),
- its marker (:class:`MarkerShape`, ROS-free: the simulator turns it into an RViz marker).

A new kind is one class decorated with :func:`register`; the scene parser, the contact model
and the markers take it from :data:`OBSTACLE_TYPES`. All in frame dsbeam_base, SI units.
"""

import dataclasses
from typing import ClassVar

import numpy as np

from .so3 import exp_so3, quaternion_aligning_z, quaternion_from_matrix


@dataclasses.dataclass(frozen=True)
class Field:
    """A scene field of an obstacle.

    ``kind``: ``position`` (3 finite numbers [m]), ``direction`` (3 numbers, not all zero;
    normalised), ``length`` (one number [m] in [low, high]), ``lengths`` (3 numbers [m], each in
    [low, high]), ``rotation`` (a rotation vector: axis times angle, 3 numbers [rad], each of
    magnitude at most ``high``). A field with a ``default`` may be left out of a scene.
    """

    kind: str
    low: float = -np.inf
    high: float = np.inf
    default: object = None     # a YAML-like value (a list for vectors)


FIELD_KINDS = ('position', 'direction', 'length', 'lengths', 'rotation')
SIZE = Field('length', 1e-4, 10.0)       # [m]: from a tenth of a millimetre to ten metres


@dataclasses.dataclass(frozen=True)
class MarkerShape:
    """What an obstacle looks like: a primitive, its pose and size, for a viewer.

    ``shape`` is ``sphere``, ``cylinder`` or ``cube``; ``orientation`` a unit quaternion
    (x, y, z, w); ``scale`` the primitive's extents along its own axes [m]; ``alpha`` opacity.
    """

    shape: str
    position: tuple
    orientation: tuple
    scale: tuple
    alpha: float = 0.5


_NO_ROTATION = (0.0, 0.0, 0.0, 1.0)
# Drawn extent of the unbounded shapes (a cylinder's length, a plane's side) [m].
_DRAWN_EXTENT = 1.0


class Obstacle:
    """Base of the obstacle types (frozen dataclasses with the fields named in FIELDS)."""

    kind: ClassVar[str]
    FIELDS: ClassVar[dict]

    def signed_distance(self, points):
        """Signed distance (N,) [m] of points (N, 3) (negative inside), outward normals (N, 3)."""
        raise NotImplementedError

    def support(self, normal):
        """Support function max_k k . normal [m] for a unit normal this obstacle returned."""
        raise NotImplementedError

    def marker(self):
        """Return the :class:`MarkerShape` that draws this obstacle."""
        raise NotImplementedError

    def penetration(self, points, arm_radius):
        """Depth (N,) [m] of a tube of ``arm_radius`` (positive inside) and outward normals."""
        distance, normal = self.signed_distance(np.asarray(points, dtype=float))
        return arm_radius - distance, normal

    def depth_along(self, point, normal, arm_radius):
        """Depth [m] of ``point`` (3,) past the obstacle's tangent plane of outward ``normal``.

        The contact iteration holds a contact's normal while it finds the force: the depth is
        then measured against that plane, a smooth function of the point.
        """
        return float(arm_radius - (np.asarray(point, dtype=float) @ normal - self.support(normal)))

    def fields(self):
        """Return the scene fields of this obstacle as plain lists and floats."""
        out = {'type': self.kind}
        for name in self.FIELDS:
            value = getattr(self, name)
            out[name] = value.tolist() if isinstance(value, np.ndarray) else float(value)
        return out


OBSTACLE_TYPES = {}


def register(cls):
    """Class decorator: make an obstacle type known to scenes, contact and markers by its kind."""
    if cls.kind in OBSTACLE_TYPES:
        raise ValueError('obstacle kind %r is registered twice' % cls.kind)
    unknown = [f.kind for f in cls.FIELDS.values() if f.kind not in FIELD_KINDS]
    if unknown:
        raise ValueError('obstacle %r has fields of unknown kind %s' % (cls.kind, unknown))
    OBSTACLE_TYPES[cls.kind] = cls
    return cls


def _unit(rel):
    norm = np.linalg.norm(rel, axis=-1)
    return norm, rel / np.maximum(norm, 1e-12)[..., None]


@register
@dataclasses.dataclass(frozen=True, eq=False)
class Sphere(Obstacle):
    """A ball of ``radius`` [m] about ``center`` (3,) [m]."""

    kind: ClassVar[str] = 'sphere'
    FIELDS: ClassVar[dict] = {'center': Field('position'), 'radius': SIZE}
    center: np.ndarray
    radius: float

    def signed_distance(self, points):
        """Signed distance (N,) [m] and outward normals (N, 3) at points (N, 3)."""
        dist, normal = _unit(points - self.center)
        return dist - self.radius, normal

    def support(self, normal):
        """Support function [m] along a unit normal."""
        return float(self.center @ normal + self.radius)

    def marker(self):
        """Return the primitive that draws it."""
        return MarkerShape('sphere', tuple(self.center), _NO_ROTATION, (2 * self.radius,) * 3)


@register
@dataclasses.dataclass(frozen=True, eq=False)
class Cylinder(Obstacle):
    """An infinite cylinder of ``radius`` [m] about the line through ``point`` along ``axis``."""

    kind: ClassVar[str] = 'cylinder'
    FIELDS: ClassVar[dict] = {'point': Field('position'), 'axis': Field('direction'),
                              'radius': SIZE}
    point: np.ndarray
    axis: np.ndarray
    radius: float

    def signed_distance(self, points):
        """Signed distance (N,) [m] and outward normals (N, 3) at points (N, 3)."""
        rel = points - self.point
        dist, normal = _unit(rel - np.outer(rel @ self.axis, self.axis))
        return dist - self.radius, normal

    def support(self, normal):
        """Support function [m] along a unit normal."""
        # Bounded only across the axis; the normals this cylinder returns are across it.
        across = normal - (normal @ self.axis) * self.axis
        return float(self.point @ normal + self.radius * np.linalg.norm(across))

    def marker(self):
        """Return the primitive that draws it."""
        return MarkerShape('cylinder', tuple(self.point), tuple(quaternion_aligning_z(self.axis)),
                           (2 * self.radius, 2 * self.radius, _DRAWN_EXTENT))


@register
@dataclasses.dataclass(frozen=True, eq=False)
class Plane(Obstacle):
    """The half-space behind the plane through ``point``; the arm stays on the ``normal`` side."""

    kind: ClassVar[str] = 'plane'
    FIELDS: ClassVar[dict] = {'point': Field('position'), 'normal': Field('direction')}
    point: np.ndarray
    normal: np.ndarray

    def signed_distance(self, points):
        """Signed distance (N,) [m] and outward normals (N, 3) at points (N, 3)."""
        return (points - self.point) @ self.normal, np.broadcast_to(self.normal, points.shape)

    def support(self, normal):
        """Support function [m] along a unit normal."""
        return float(self.point @ normal)

    def marker(self):
        """Return the primitive that draws it."""
        return MarkerShape('cube', tuple(self.point), tuple(quaternion_aligning_z(self.normal)),
                           (_DRAWN_EXTENT, _DRAWN_EXTENT, 1e-3), alpha=0.3)


@register
@dataclasses.dataclass(frozen=True, eq=False)
class Box(Obstacle):
    """A box: ``center`` (3,) [m], edge lengths ``size`` (3,) [m] along its own axes.

    Its axes are the base axes turned by the rotation vector ``rotation`` (3,) [rad] (default:
    no turn).
    """

    kind: ClassVar[str] = 'box'
    FIELDS: ClassVar[dict] = {'center': Field('position'), 'size': Field('lengths', 1e-4, 10.0),
                              'rotation': Field('rotation', -2 * np.pi, 2 * np.pi,
                                                [0.0, 0.0, 0.0])}
    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        # The box's axes as columns (base frame), computed once.
        object.__setattr__(self, 'axes', exp_so3(np.asarray(self.rotation, dtype=float)))

    def signed_distance(self, points):
        """Signed distance (N,) [m] and outward normals (N, 3) at points (N, 3)."""
        rel = (points - self.center) @ self.axes          # in the box's own axes
        side = np.where(rel >= 0, 1.0, -1.0)
        excess = np.abs(rel) - self.size / 2          # per axis: > 0 beyond that pair of faces
        dist_out, normal_out = _unit(np.maximum(excess, 0.0) * side)
        # Inside (every excess <= 0): the nearest face, the axis of the largest excess.
        rows = np.arange(len(rel))
        nearest = np.argmax(excess, axis=-1)
        normal_in = np.zeros_like(rel)
        normal_in[rows, nearest] = side[rows, nearest]
        inside = np.all(excess <= 0, axis=-1)
        distance = np.where(inside, excess[rows, nearest], dist_out)
        return distance, np.where(inside[:, None], normal_in, normal_out) @ self.axes.T

    def support(self, normal):
        """Support function [m] along a unit normal."""
        return float(self.center @ normal + np.abs(normal @ self.axes) @ self.size / 2)

    def marker(self):
        """Return the primitive that draws it."""
        return MarkerShape('cube', tuple(self.center), tuple(quaternion_from_matrix(self.axes)),
                           tuple(self.size))
