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
        if ob.kind == 'sphere':
            m = _marker('obstacles', i, Marker.SPHERE, stamp, (0.8, 0.2, 0.2, 0.5),
                        (2 * ob.radius,) * 3)
        elif ob.kind == 'cylinder':
            m = _marker('obstacles', i, Marker.CYLINDER, stamp, (0.8, 0.2, 0.2, 0.5),
                        (2 * ob.radius, 2 * ob.radius, 1.0))
            # Orient the marker's z axis along the cylinder axis.
            z = np.array([0.0, 0.0, 1.0])
            axis = np.cross(z, ob.vector)
            angle = np.arctan2(np.linalg.norm(axis), z @ ob.vector)
            if np.linalg.norm(axis) > 1e-12:
                axis = axis / np.linalg.norm(axis) * np.sin(angle / 2)
                m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z = axis
                m.pose.orientation.w = float(np.cos(angle / 2))
        else:
            m = _marker('obstacles', i, Marker.CUBE, stamp, (0.8, 0.2, 0.2, 0.3), (1.0, 1.0, 1e-3))
        m.pose.position = _point(ob.point)
        out.markers.append(m)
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
