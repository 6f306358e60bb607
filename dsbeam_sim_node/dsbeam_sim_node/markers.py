"""RViz markers of the simulated arm: backbone, disks, racks, obstacles and load arrows."""

import numpy as np
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

FRAME = 'dsbeam_base'


def _point(p):
    return Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _marker(ns, ident, kind, stamp, rgba, scale):
    m = Marker()
    m.header.frame_id = FRAME
    m.header.stamp = stamp
    m.ns, m.id, m.type, m.action = ns, ident, kind, Marker.ADD
    m.color.r, m.color.g, m.color.b, m.color.a = rgba
    m.scale.x, m.scale.y, m.scale.z = scale
    m.pose.orientation.w = 1.0
    return m


# The primitives an obstacle may be drawn with (obstacles.MarkerShape.shape).
_PRIMITIVES = {'sphere': Marker.SPHERE, 'cylinder': Marker.CYLINDER, 'cube': Marker.CUBE}


def obstacle_marker(shape, ident, stamp):
    """Marker of an obstacle from its ROS-free :class:`MarkerShape` (namespace ``obstacles``)."""
    m = _marker('obstacles', ident, _PRIMITIVES[shape.shape], stamp, (0.8, 0.2, 0.2, shape.alpha),
                shape.scale)
    m.pose.position = _point(shape.position)
    q = m.pose.orientation
    q.x, q.y, q.z, q.w = (float(v) for v in shape.orientation)
    return m


def arm_markers(geometry, x, backbone_points, frames, scene, stamp):
    """MarkerArray of the arm (configuration x, sampled backbone and frames) in ``scene``."""
    out = MarkerArray()
    backbone = _marker('backbone', 0, Marker.LINE_STRIP, stamp, (0.9, 0.9, 0.9, 1.0),
                       (0.004, 0.0, 0.0))
    backbone.points = [_point(p) for p in backbone_points]
    out.markers.append(backbone)
    disks = _marker('disks', 0, Marker.SPHERE_LIST, stamp, (0.3, 0.5, 0.9, 0.8),
                    (2 * geometry.rack_circumradius,) * 3)
    disks.points = [_point(p) for p in backbone_points[::2]]
    out.markers.append(disks)
    length = x[0]
    s = np.linspace(0.0, length, len(backbone_points))
    for j, pts in enumerate(geometry.rack_paths(length, backbone_points, frames)):
        rack = _marker('racks', j, Marker.LINE_STRIP, stamp,
                       (0.9, 0.6, 0.1, 1.0) if j < 3 else (0.2, 0.8, 0.3, 1.0), (0.0015, 0, 0))
        rack.points = [_point(p) for p in pts]
        out.markers.append(rack)
    for i, ob in enumerate(scene.obstacles):
        out.markers.append(obstacle_marker(ob.marker(), i, stamp))
    for i, load in enumerate(scene.loads):
        if load['s'] > length:
            continue
        k = int(np.argmin(np.abs(s - load['s'])))
        arrow = _marker('loads', i, Marker.ARROW, stamp, (1.0, 1.0, 0.0, 1.0), (0.002, 0.004, 0))
        force = np.asarray(load['force'])
        tail = backbone_points[k] - 0.02 * force / max(np.linalg.norm(force), 1e-12)
        arrow.points = [_point(tail), _point(backbone_points[k])]
        out.markers.append(arrow)
    return out
