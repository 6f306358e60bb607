"""Seeded configuration sets for the kinematics tests."""

import numpy as np


def random_configurations(geometry, rng, count, bend=1.0, planar=False):
    """Return valid configurations over the workspace; ``bend`` scales toward the limit."""
    kmax = geometry.max_curvature * bend
    length = rng.uniform(geometry.length_min, geometry.length_max, count)
    a = rng.uniform(-1, 1, (count, 2)) * kmax / np.sqrt(2)
    b = rng.uniform(-1, 1, (count, 2)) * kmax / np.sqrt(2) / length[:, None]
    if planar:
        direction = rng.normal(size=(count, 2))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        a = direction * rng.uniform(-1, 1, (count, 1)) * kmax / 2
        b = direction * rng.uniform(-1, 1, (count, 1)) * kmax / 2 / length[:, None]
    xs = np.column_stack([length, a, b])
    # Scale any that leave the bend limit back inside it.
    tip = xs[:, 1:3] + xs[:, 3:5] * length[:, None]
    peak = geometry.rack_circumradius * np.maximum(np.linalg.norm(xs[:, 1:3], axis=1),
                                                   np.linalg.norm(tip, axis=1))
    scale = np.minimum(1.0, geometry.bend_limit * bend / np.maximum(peak, 1e-300))
    xs[:, 1:] *= scale[:, None]
    return xs


def rods_on_a_circle(radius, angles):
    """A disk design's layout: parallel rods at ``radius`` [m] and these angles [rad]."""
    return [{'proximal': [radius * np.cos(p), radius * np.sin(p)],
             'distal': [radius * np.cos(p), radius * np.sin(p)]} for p in angles]


# The disk-resolved tests' arm: L = 0.3 m of a 0.4 m body, 30 disks; the three parallel racks
# of the default triangle (rho = 12 mm) as a layout of their own.
DISK_L = 0.3
DISK_BASE = {'length': DISK_L, 'body_length': 0.4, 'disk_count': 30}
PARALLEL_ANGLES = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
PARALLEL = rods_on_a_circle(0.012, PARALLEL_ANGLES)
