"""The arm as a Foxglove ``SceneUpdate``: backbone, disks, racks, tip frame, the mean-angle line.

Built from an arm state (configuration, tip pose, mean-angle line) with the kinematics library,
so the same scene shows the controller's estimate over CAN and the simulator's truth. No ROS
import: the node converts messages to :class:`ArmView` and logs what this returns.

Entities (frame ``dsbeam_base``, lengths in m):

- ``backbone``: the centre line (``samples`` points of the exact_3d tier) and the guide disk;
- ``disks``: one thin cylinder every ``disk_pitch`` along the backbone, normal to it;
- ``racks``: the six racks (parallel orange, convergent green) at their offsets;
- ``tip``: the tip frame (x red, y green, z blue arrows);
- ``mean_angle``: the line through the base the tip stays on under length-preserving loads
  (the paper's distal stability), and the tip's offset from it (magenta);
- ``goal``: a target tip position and direction, when one is given.
"""

import dataclasses

import foxglove.messages as fm
import numpy as np

from ..kinematics import make_tier
from ..kinematics.so3 import quaternion_from_matrix

FRAME = 'dsbeam_base'
PARALLEL, CONVERGENT = (0.95, 0.6, 0.1, 1.0), (0.2, 0.8, 0.3, 1.0)
IDENTITY = np.eye(3)
IDENTITY.flags.writeable = False


@dataclasses.dataclass(frozen=True)
class ArmView:
    """What the scene shows of one arm state (SI units, frame dsbeam_base)."""

    x: np.ndarray                    # configuration (L, ax, ay, bx, by), (5,)
    tip_position: np.ndarray         # (3,) [m]
    tip_rotation: np.ndarray         # (3, 3)
    mean_angle_line: np.ndarray      # unit direction through the base, (3,)
    stamp_ns: int = 0
    goal: tuple = None               # (tip position (3,), unit direction (3,)) or None


def _vec(p):
    return fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _point(p):
    return fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _color(rgba):
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(position, rotation=IDENTITY):
    q = quaternion_from_matrix(rotation)
    return fm.Pose(position=_vec(position),
                   orientation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def _rotation_to(axis_from, axis_to):
    """A rotation taking unit vector ``axis_from`` to unit vector ``axis_to`` (3, 3)."""
    a, b = np.asarray(axis_from, float), np.asarray(axis_to, float)
    v, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


class ArmScene:
    """Build the ``SceneUpdate`` of an :class:`ArmView` for one arm geometry."""

    def __init__(self, geometry, samples=41, disk_pitch=0.01):
        if samples < 2 or not disk_pitch > 0:
            raise ValueError('samples must be >= 2 and disk_pitch > 0, got %r and %r' % (
                samples, disk_pitch))
        self.geometry = geometry
        self.tier = make_tier('exact_3d')
        self.samples, self.disk_pitch = int(samples), float(disk_pitch)

    def shapes(self, view):
        """The scene's geometry as arrays [m] (what ``update`` draws).

        Returns a dict: ``backbone`` (K, 3), ``frames`` (K, 3, 3), ``disks`` (D,) indices into
        the backbone, ``racks`` (6, K, 3), ``mean_line`` (2, 3) from the base, ``offset`` (2, 3)
        from the tip's foot on that line to the tip.
        """
        x = np.asarray(view.x, dtype=float)
        s = np.linspace(0.0, float(x[0]), self.samples)
        points, frames = self.tier.backbone(self.geometry, x, s)
        count = max(1, int(np.floor(float(x[0]) / self.disk_pitch)))
        disks = np.unique(np.round(np.linspace(0, len(points) - 1, count + 1)).astype(int))
        direction = np.asarray(view.mean_angle_line, dtype=float)
        tip = np.asarray(view.tip_position, dtype=float)
        along = float(tip @ direction)
        return {'backbone': points, 'frames': frames, 'disks': disks,
                'racks': self.geometry.rack_paths(x[0], points, frames),
                'mean_line': np.array([np.zeros(3), 1.25 * max(along, 0.0) * direction]),
                'offset': np.array([along * direction, tip])}

    def update(self, view):
        """The SceneUpdate of ``view`` (replacing the previous one entity by entity)."""
        stamp = fm.Timestamp(sec=view.stamp_ns // 10**9, nsec=view.stamp_ns % 10**9)
        shape = self.shapes(view)
        points, frames = shape['backbone'], shape['frames']
        radius = self.geometry.rack_circumradius

        def entity(ident, **primitives):
            return fm.SceneEntity(timestamp=stamp, frame_id=FRAME, id=ident, frame_locked=True,
                                  **primitives)

        def line(pts, thickness, rgba):
            return fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=thickness,
                                    points=[_point(p) for p in pts], color=_color(rgba))

        def disk(position, rotation, diameter, height, rgba):
            return fm.CylinderPrimitive(pose=_pose(position, rotation),
                                        size=_vec((diameter, diameter, height)), bottom_scale=1.0,
                                        top_scale=1.0, color=_color(rgba))

        def arrow(position, direction, length, rgba, rotation=IDENTITY):
            return fm.ArrowPrimitive(
                pose=_pose(position, rotation @ _rotation_to((1, 0, 0), direction)),
                shaft_length=length, shaft_diameter=0.0015, head_length=0.3 * length,
                head_diameter=0.004, color=_color(rgba))

        entities = [
            entity('backbone', lines=[line(points, 0.003, (0.9, 0.9, 0.9, 1.0))],
                   cylinders=[disk((0, 0, -0.002), IDENTITY, 3 * radius, 0.004,
                                   (0.5, 0.5, 0.5, 1.0))]),
            entity('disks', cylinders=[disk(points[k], frames[k], 2 * radius, 0.0015,
                                            (0.3, 0.5, 0.9, 0.8)) for k in shape['disks']]),
            entity('racks', lines=[line(path, 0.0015, PARALLEL if j < 3 else CONVERGENT)
                                   for j, path in enumerate(shape['racks'])]),
            entity('tip', arrows=[arrow(view.tip_position, axis, 0.02, rgba,
                                        np.asarray(view.tip_rotation))
                                  for axis, rgba in (((1, 0, 0), (1, 0.2, 0.2, 1)),
                                                     ((0, 1, 0), (0.2, 1, 0.2, 1)),
                                                     ((0, 0, 1), (0.3, 0.5, 1, 1)))]),
            entity('mean_angle', lines=[line(shape['mean_line'], 0.001, (0.8, 0.8, 0.2, 0.9)),
                                        line(shape['offset'], 0.002, (0.9, 0.2, 0.9, 1.0))]),
        ]
        if view.goal is not None:
            position, direction = (np.asarray(v, dtype=float) for v in view.goal)
            entities.append(entity('goal', arrows=[arrow(position, direction, 0.02,
                                                         (1.0, 0.8, 0.0, 1.0))]))
        return fm.SceneUpdate(entities=entities)
