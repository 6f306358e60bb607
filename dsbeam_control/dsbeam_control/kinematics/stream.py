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

For rack sets further apart (a state published at 50 Hz of a move at the rack speed limit: up
to a millimetre), :meth:`RackStream.track` takes chord steps until what they still owe (from
their contraction) is within ``TRACK_CONVERGE`` of rack (up to ``1 + TRACK_STEPS`` rack
evaluations from an anchor up to ``TRACK_REANCHOR`` away): the least-squares solution at every
update (see its docstring for how close), where a full solve takes several Jacobians.

The anchor (a full solve, its Jacobian, inverse and consistency direction) is renewed when the
step moved any rack by more than ``reanchor_step`` (the chord is then too far from the
Jacobian), or after ``reanchor_every`` updates; a full solve also checks the arm's limits.
Between anchors, a converged update whose steps contracted by more than ``REFRESH_RATIO``
each (the arm has moved on from the Jacobian's configuration) takes the Jacobian anew at its
own converged estimate (:meth:`RackStream.accept`): no solve, and the next updates converge in
as few steps as after an anchor, where a stale Jacobian let updates of a moving arm run out of
steps and take a full solve (one state in 35 along the moves of
``benchmarks/stream_refresh_benchmark.py``).
"""


import numpy as np

from .estimation import COLUMN_SCALE, configuration_from_racks, inverse_and_direction
from .racks import ExactRacksFloats, exact_jacobian
from .validation import finite_array

# [m] Rack positions beyond this are not stepped to (their squares would overflow); the full
# solve of a new anchor refuses them with the reason.
_FAR = 1e3
REFINE_STEPS = 2   # chord steps after the first one when an estimate must converge
# track(): converged to TRACK_CONVERGE [m] of rack (an 8000th of an encoder count) by up to
# TRACK_STEPS more chord steps, from an anchor up to TRACK_REANCHOR [m] away (the Euclidean
# norm of the six rack moves of the first step: the reanchor_step of a tracking stream).
TRACK_CONVERGE = 1e-9
TRACK_STEPS = 4
TRACK_REANCHOR = 5e-3
# A converged update whose chord steps contracted by more than this ratio each refreshes the
# Jacobian at its estimate (a fiftieth: with it, the steps an update may take still converge
# from a first step a hundred times the tolerance; convergence fails from about a tenth on).
REFRESH_RATIO = 0.02
# [m] Steps smaller than this say nothing of the contraction (rounding of the rack map).
_RATIO_FLOOR = 1e-12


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
    refresh_ratio : float
        Take the Jacobian anew at a converged estimate whose steps contracted by more than
        this each (``REFRESH_RATIO``; ``inf``: never, only anchors renew it).
    """

    def __init__(self, geometry, nodes=4, reanchor_step=2e-4, reanchor_every=250,
                 refresh_ratio=REFRESH_RATIO):
        if not refresh_ratio > 0:
            raise ValueError('refresh_ratio must be > 0 (inf: never), got %r' % (refresh_ratio,))
        self.geometry, self.nodes = geometry, nodes
        self.refresh_ratio = refresh_ratio
        self._racks = ExactRacksFloats(geometry, nodes)
        self.reanchor_step, self.reanchor_every = reanchor_step, reanchor_every
        self._reanchor_sq = reanchor_step ** 2     # on the rack move's Euclidean norm
        self.x = None
        self.anchors = 0          # full solves so far (for the benchmark)
        self.refreshes = 0        # Jacobians taken anew at a converged estimate, no solve
        self._since = 0
        self._proposed = None
        self._ratio = 0.0         # the last proposal's contraction per step

    def anchor(self, racks, initial=None):
        """Restart the stream at ``racks`` (6,) with a full solve; (residual, residual_vector).

        The solve starts from ``initial`` or the last estimate. Raises KinematicsError outside
        the arm.
        """
        est = configuration_from_racks(self.geometry, racks, nodes=self.nodes, tol=1e-10,
                                       initial=self.x if initial is None else initial)
        self._velocity = np.zeros(5)
        self.x = est.x
        self._take_jacobian(self.x)
        self._since = 0
        self.anchors += 1
        self._proposed = None
        return est.residual, est.residual_vector

    def _take_jacobian(self, x):
        self._jac = exact_jacobian(self.geometry, x, self.nodes)
        self._solve, self._direction = inverse_and_direction(self._jac, COLUMN_SCALE)

    def propose(self, racks, converge=None, steps=REFINE_STEPS, bounded=False):
        """One chord step towards ``racks`` (6,) [m], not yet taken (:meth:`accept` takes it).

        With ``converge`` [m], up to ``steps`` more chord steps (one rack evaluation
        each) follow until the last one moves no rack by more than ``converge``: the estimate
        is then the least-squares solution to about that much of rack (a caller that decides
        limits on it needs this; a step alone can lag a full solve by counts where the rack
        map is ill-conditioned, at short L). ``bounded``: converged only when the error the steps
        still owe, estimated from their contraction, is within ``converge`` (a chord far from
        its anchor contracts slowly; the last step alone then understates it).

        Returns (x, residual, residual_vector) as :meth:`update`, or None when the stream needs
        a new anchor instead (the first rack set, a large move, ``reanchor_every`` steps, or
        no convergence). Raises KinematicsError for non-finite or wrongly shaped racks.
        """
        self._proposed, self._ratio = None, 0.0
        q = np.asarray(racks, dtype=float)
        if q.shape != (6,) or not np.abs(q).max() < _FAR:      # NaN compares False
            finite_array('racks', racks, (6,))    # raises with the reason, or: finite but far
            return None                           # off (1e300): the full solve judges it
        if self.x is None or self._since >= self.reanchor_every:
            return None
        # Predict from the last move (the racks move smoothly), then correct by one chord step.
        start = self.x + self._velocity
        error = q - self._racks(start)
        step = self._solve @ error
        moved = self._jac @ step
        if moved @ moved > self._reanchor_sq:
            return None
        x = start + step
        vector = error - moved
        if converge is not None:
            last = float(np.abs(moved).max())
            for _ in range(steps):
                error = q - self._racks(x)
                step = self._solve @ error
                moved = self._jac @ step
                x = x + step
                vector = error - moved
                size = float(np.abs(moved).max())
                # With ``bounded``, what the steps still owe (a geometric series of ratio
                # size / last) must be within ``converge``, not only the last step.
                # (A step within rounding owes nothing: a rack set already converged to.)
                left = size if not bounded or size <= _RATIO_FLOOR else (
                    size * size / (last - size) if size < last else np.inf)
                ratio = size / last if last > _RATIO_FLOOR else 0.0
                if left <= converge:
                    break
                last = size
            else:
                return None
            self._ratio = ratio
        self._proposed = x
        return x, float(self._direction @ vector), vector

    def accept(self):
        """Take the step of the last :meth:`propose`.

        A converged proposal whose steps contracted slowly takes the Jacobian anew at its
        estimate (the module docstring); the chord of the next update starts from there.
        """
        x, self._proposed = self._proposed, None
        self._velocity = x - self.x
        self.x = x
        self._since += 1
        if self._ratio > self.refresh_ratio:
            self._take_jacobian(x)
            self.refreshes += 1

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
        return self._take(self.propose(racks), racks)

    def track(self, racks):
        """Advance to rack set ``racks`` (6,) [m], converged (see the module docstring).

        For rack sets further apart than one chord step follows: within 1e-8 m of rack of the
        full solve an anchor takes, 1e-7 m at short L and strong bends (``test_stream.py``
        holds it to the state's 5e-7 m). Returns and raises as :meth:`update`. Use a stream
        of ``reanchor_step=TRACK_REANCHOR``.
        """
        return self._take(self.propose(racks, TRACK_CONVERGE, TRACK_STEPS, bounded=True),
                          racks)

    def _take(self, proposed, racks):
        if proposed is None:
            residual, vector = self.anchor(racks)
            return self.x, residual, vector
        self.accept()
        return proposed
