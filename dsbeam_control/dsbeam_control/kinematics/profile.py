"""Shapes with an arbitrary curvature profile u(s), sampled at Gauss-Legendre nodes.

The linear family u = a + b s is what held racks produce without loads; loads, contacts and
the paper's Fourier deformations give other profiles. These functions take u at the nodes
``s_k = L t_k`` of :func:`gauss_legendre` and return exact rack lengths.
"""

import numpy as np

from .racks import gauss_legendre
from .validation import KinematicsError, finite_array


def nodes_for(length, nodes):
    """Arc lengths s_k = L t_k [m] and quadrature weights L w_k for ``nodes`` nodes on [0, L]."""
    t, w = gauss_legendre(nodes)
    return length * t, length * w


def rack_lengths_of_profile(geometry, length, u_nodes):
    """Exact rack lengths for a curvature profile given at the Gauss-Legendre nodes.

    Parameters
    ----------
    geometry : ArmGeometry
    length : float
        Exposed length L [m].
    u_nodes : array_like, shape (n, 2)
        u(s_k) at s_k = L t_k, body frame [1/m].

    Returns
    -------
    ndarray, shape (6,) [m]

    Raises
    ------
    KinematicsError
        If a rack folds (w <= 0 at a node).
    """
    u = finite_array('curvature samples', u_nodes, (-1, 2))
    s, wl = nodes_for(length, len(u))
    d = (geometry.rack_offsets_at_guide(length)[None]
         + geometry.rack_slopes()[None] * s[:, None, None])
    w = 1 + u[:, None, 0] * d[..., 1] - u[:, None, 1] * d[..., 0]           # (n, 6)
    if np.any(w <= 0):
        raise KinematicsError('a rack folds: w = 1 + u x d reaches %.3g' % w.min())
    e2 = np.sum(geometry.rack_slopes() ** 2, axis=1)
    return wl @ np.sqrt(w * w + e2)
