"""Configuration along a stream of nearby rack sets: one chord Gauss-Newton step per update.

A simulator or driver sees the racks move a little per cycle (at most the rack speed times the
period: 0.1 mm at 0.05 m/s and 500 Hz). Instead of a full least-squares solve per cycle
(:func:`configuration_from_racks`, several Jacobians), each update takes one step
``x += P (q - q(x))`` with ``P`` the column-scaled least-squares inverse of the exact rack
Jacobian at an anchor configuration: one rack evaluation per update. Each update starts from
the last one extrapolated by the last move, so a smooth stream leaves only a second-order lag;
the error left by a step is carried into the next one, so the estimate tracks the full solution.

Accuracy: at the rack speed limit and 500 Hz within 1e-7 m of a full solve in rack space (a
seventieth of an encoder count), 1e-9 m along the simulator benchmark's motion.

The anchor (a full solve, its Jacobian, inverse and consistency direction) is renewed when the
step moved any rack by more than ``reanchor_step`` (the chord is then too far from the
Jacobian), or after ``reanchor_every`` updates; a full solve also checks the arm's limits.
"""

import math

import numpy as np

from .estimation import COLUMN_SCALE, configuration_from_racks, consistency_direction
from .racks import ExactRacksFloats, _jacobian_exact
from .validation import finite_array


class RackStream:
    """Track the configuration (5,) of a stream of rack sets (6,).

    Parameters
    ----------
    geometry : ArmGeometry
    nodes : int
        Gauss-Legendre nodes of the rack map (4 gives 1e-16 m at typical bends).
    reanchor_step : float
        Renew the anchor when one update moves the racks by more than this [m] (Euclidean
        norm of the six moves).
    reanchor_every : int
        Renew the anchor at least this often (a full solve, with the limit check).
    """

    def __init__(self, geometry, nodes=4, reanchor_step=2e-4, reanchor_every=250):
        self.geometry, self.nodes = geometry, nodes
        self._racks = ExactRacksFloats(geometry, nodes)
        self.reanchor_step, self.reanchor_every = reanchor_step, reanchor_every
        self._reanchor_sq = reanchor_step ** 2     # on the rack move's Euclidean norm
        self.x = None
        self.anchors = 0          # full solves so far (for the benchmark)
        self._since = 0

    def _anchor(self, q):
        est = configuration_from_racks(self.geometry, q, nodes=self.nodes, tol=1e-10,
                                       initial=self.x)
        self._velocity = np.zeros(5)
        self.x = est.x
        self._jac = _jacobian_exact(self.geometry, self.x, self.nodes)
        self._solve = np.linalg.pinv(self._jac * COLUMN_SCALE) * COLUMN_SCALE[:, None]
        self._direction = consistency_direction(self._jac)
        self._since = 0
        self.anchors += 1
        return est.residual, est.residual_vector

    def update(self, racks):
        """Advance to rack set ``racks`` (6,) [m].

        Returns
        -------
        x : ndarray (5,)
        residual : float
            Consistency residual [m] (along the anchor's consistency direction).
        residual_vector : ndarray (6,)
            q - q(x) to first order [m].

        Raises KinematicsError (from the full solve) for a rack set outside the arm.
        """
        q = np.asarray(racks, dtype=float)
        if q.shape != (6,) or not math.isfinite(q @ q):
            q = finite_array('racks', racks, (6,))      # raises with the reason
        if self.x is None or self._since >= self.reanchor_every:
            residual, vector = self._anchor(q)
            return self.x, residual, vector
        # Predict from the last move (the racks move smoothly), then correct by one chord step.
        start = self.x + self._velocity
        error = q - self._racks(start)
        step = self._solve @ error
        moved = self._jac @ step
        if moved @ moved > self._reanchor_sq:
            residual, vector = self._anchor(q)
            return self.x, residual, vector
        x = start + step
        self._velocity = x - self.x
        self.x = x
        self._since += 1
        vector = error - moved
        return self.x, float(self._direction @ vector), vector
