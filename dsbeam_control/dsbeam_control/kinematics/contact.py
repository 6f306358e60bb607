"""Contact of the backbone with rigid obstacles: sphere, infinite cylinder, half-space.

One contact force per obstacle, at the backbone node that penetrates deepest, along the
obstacle's outward normal there. Inside the statics fixed point its magnitude is a scalar root
find on that penetration: a first step of ``gain`` [N/m] times the depth, then secant steps, and
never a pull (force >= 0). At convergence the penetration is zero and the force is the contact
reaction; ``gain`` sets the speed of convergence, not the answer. A wide contact patch is
represented by its deepest point (a point contact).
"""

import dataclasses

import numpy as np

from .statics import PointLoad


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A rigid obstacle: ``kind`` sphere, cylinder or plane, with its parameters (dsbeam_base)."""

    kind: str
    point: np.ndarray
    vector: np.ndarray       # cylinder axis or plane normal (unit); zero for a sphere
    radius: float            # zero for a plane

    def penetration(self, points, arm_radius):
        """Depth (N,) [m] (positive inside) and outward unit normals (N, 3) at ``points``."""
        rel = points - self.point
        if self.kind == 'plane':
            depth = arm_radius - rel @ self.vector
            return depth, np.broadcast_to(self.vector, points.shape)
        if self.kind == 'cylinder':
            rel = rel - np.outer(rel @ self.vector, self.vector)
        dist = np.linalg.norm(rel, axis=1)
        normal = rel / np.maximum(dist, 1e-12)[:, None]
        return self.radius + arm_radius - dist, normal




class PointContact:
    """Point contacts of the backbone (a tube of ``arm_radius``) with ``obstacles``."""

    def __init__(self, obstacles, gain, arm_radius):
        self.obstacles = tuple(obstacles)
        self.gain = float(gain)
        self.arm_radius = float(arm_radius)

    def deepest(self, s, positions):
        """Per obstacle: (depth [m], arc length [m], outward normal (3,)) of the deepest node."""
        out = []
        for obstacle in self.obstacles:
            depth, normal = obstacle.penetration(positions, self.arm_radius)
            k = int(np.argmax(depth))
            out.append((float(depth[k]), float(s[k]), np.array(normal[k])))
        return out

    def max_penetration(self, positions):
        """Deepest penetration of any node into any obstacle [m] (0 when clear)."""
        depth = [np.max(o.penetration(positions, self.arm_radius)[0]) for o in self.obstacles]
        return max(0.0, *depth) if depth else 0.0


def solve_with_contact(solve, contact, tol=1e-7, max_solves=40):
    """Solve statics with point contacts: a secant root find on each contact force.

    Parameters
    ----------
    solve : callable(extra_loads) -> StaticsResult
        The statics without contact, given extra point loads.
    contact : PointContact
    tol : float
        Allowed penetration at convergence [m].

    Returns
    -------
    result : StaticsResult
    forces : list of float
        Contact force magnitude per obstacle [N].
    """
    from .statics import StaticsError
    count = len(contact.obstacles)
    forces = np.zeros(count)
    history = [[] for _ in range(count)]   # (force, depth) pairs per obstacle
    result = solve([])
    for _ in range(max_solves):
        deepest = contact.deepest(result.s, result.positions)
        done = all((d <= tol and f == 0.0) or abs(d) <= tol
                   for (d, _, _), f in zip(deepest, forces, strict=True))
        if done:
            return result, forces.tolist()
        loads = []
        for i, (depth, s_contact, normal) in enumerate(deepest):
            history[i].append((forces[i], depth))
            if len(history[i]) >= 2 and history[i][-1][0] != history[i][-2][0]:
                (f0, d0), (f1, d1) = history[i][-2], history[i][-1]
                slope = (d1 - d0) / (f1 - f0)
                new = f1 - d1 / slope if slope < 0 else f1 + contact.gain * d1
            else:
                new = forces[i] + contact.gain * depth
            forces[i] = max(0.0, new)
            if forces[i] > 0:
                loads.append(PointLoad(s_contact, forces[i] * normal))
        result = solve(loads)
    raise StaticsError('contact did not settle in %d statics solves (penetration %.3g m)'
                       % (max_solves, contact.max_penetration(result.positions)))
