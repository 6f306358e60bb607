"""Disk-chain model: the hardware's own discretisation (the ``disk_chain`` tier).

The guide disks sit on the body at multiples of the disk pitch from the distal disk, so with
exposed length L the exposed disks are at s_k = L - k p (k = 0, 1, ...) and the guide exit is a
station at s = 0. Between neighbouring stations the rolling-contact joint of the central chain
takes the whole bending of that segment, R_{k+1} = R_k exp(Omega_k) with Omega_k the segment's
Magnus exponent, concentrated at the segment's middle: the backbone is straight for h/2, turns,
and is straight for h/2 again. Each rack runs as straight chords between its holes
r_k + R_k d_j(s_k) in consecutive disks. The tip is the distal disk's pose.
"""

import functools

import numpy as np

from .differences import difference_jacobian
from .racks import RackMap
from .shape import magnus_exponent, with_z
from .so3 import exp_so3


def stations(geometry, length):
    """Arc lengths of the guide exit and the exposed disks, ascending, shape (K + 1,)."""
    count = int(np.floor(length / geometry.disk_pitch * (1 + 1e-12)))
    disks = length - geometry.disk_pitch * np.arange(count + 1)
    disks = disks[disks > 1e-12 * geometry.disk_pitch]
    return np.concatenate([[0.0], disks[::-1]])


def _segments(geometry, x):
    s = stations(geometry, x[0])
    h = np.diff(s)
    turn = exp_so3(magnus_exponent(x, s[:-1], h))   # (S, 3, 3) joint rotation of each segment
    return s, h, turn


def _hole_offsets(geometry, x, s):
    """Rack hole offsets (K, 6, 3) at stations s in each station's frame."""
    d0 = geometry.rack_offsets_at_guide(x[0])        # (6, 2)
    d = d0[None] + geometry.rack_slopes()[None] * s[:, None, None]
    return with_z(d)


def rack_lengths_disk_chain(geometry, x):
    """Rack lengths as sums of straight chords between disk holes, shape (6,) [m]."""
    s, h, turn = _segments(geometry, x)
    holes = _hole_offsets(geometry, x, s)            # (K, 6, 3)
    half = np.zeros((len(h), 3))
    half[:, 2] = h / 2
    # Chord from the hole in station k to the hole in station k+1, in station k's frame.
    far = half[:, None, :] + np.einsum('sij,srj->sri', turn, half[:, None, :] + holes[1:])
    chords = far - holes[:-1]
    return np.linalg.norm(chords, axis=-1).sum(axis=0)


def backbone_disk_chain(geometry, x):
    """Station arc lengths (K,), positions (K, 3) and frames (K, 3, 3) of the disk chain."""
    s, h, turn = _segments(geometry, x)
    positions = np.zeros((len(s), 3))
    rotations = np.empty((len(s), 3, 3))
    rotations[0] = np.eye(3)
    for k in range(len(h)):
        axis = rotations[k][:, 2]
        rotations[k + 1] = rotations[k] @ turn[k]
        positions[k + 1] = positions[k] + (axis + rotations[k + 1][:, 2]) * h[k] / 2
    return s, positions, rotations


def tip_pose_disk_chain(geometry, x):
    """Pose of the distal disk: ((3,), (3, 3))."""
    _, positions, rotations = backbone_disk_chain(geometry, x)
    return positions[-1], rotations[-1]


def rack_jacobian_disk_chain(geometry, x, step=1e-7):
    """dq/dx of :func:`rack_lengths_disk_chain` by central differences, (6, 5)."""
    return difference_jacobian(lambda y: rack_lengths_disk_chain(geometry, y), x, step)


@functools.lru_cache(maxsize=1)
def disk_chain_map():
    """The disk chain's rack map (chords between disk holes; Jacobian by differences)."""
    return RackMap('disk_chain', rack_lengths_disk_chain, rack_jacobian_disk_chain)
