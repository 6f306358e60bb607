"""A snapshot of the arm's state: what the nodes publish as dsbeam_msgs/ArmState."""

import dataclasses

import numpy as np

from .configuration import curvature_integrals
from .so3 import exp_so3


@dataclasses.dataclass(frozen=True)
class ArmSnapshot:
    """One evaluation of the simulated arm (SI units, dsbeam_base)."""

    racks: np.ndarray              # (6,) rack positions used [m]
    x: np.ndarray                  # (5,) configuration (the linear part under load)
    tip_position: np.ndarray       # (3,)
    tip_rotation: np.ndarray       # (3, 3)
    backbone: np.ndarray | None    # (K, 3) sampled backbone positions (None: on demand)
    frames: np.ndarray | None      # (K, 3, 3) sampled backbone frames
    residual: float                # consistency residual [m]
    rack_strain: np.ndarray        # (6,)
    tensions: np.ndarray           # (6,) or (0,) [N]
    tier: str                      # what produced it: the controller's model tier (exact_3d,
    tier_reason: str               # ...) or the simulator's scene physics (kinematic, ...)
    ignored: tuple
    valid: bool
    message: str
    penetration: float = 0.0       # deepest contact penetration [m]
    bay_buckling: float = float('nan')   # disks physics: smallest bay buckling factor

    def tip_angle(self):
        """U = int u ds, body (x, y) [rad] (of the linear part under load)."""
        return curvature_integrals(self.x)[0]

    def mean_angle(self):
        """U - V / L [rad]."""
        u_int, v_int = curvature_integrals(self.x)
        return u_int - v_int / self.x[0]

    def mean_angle_line(self):
        """Return the unit direction of the tip's line through the base, and the tip's offset."""
        return self.angles()[2:]

    def angles(self):
        """(tip angle (2,), mean angle (2,) [rad], line direction (3,), tip offset [m]) at once.

        The four figures of :meth:`tip_angle`, :meth:`mean_angle` and :meth:`mean_angle_line`
        from one evaluation of the curvature integrals (an ArmState carries all of them).
        """
        u_int, v_int = curvature_integrals(self.x)
        m = u_int - v_int / self.x[0]
        direction = exp_so3(np.array([m[0], m[1], 0.0]))[:, 2]
        tip = self.tip_position
        return (u_int, m, direction,
                float(np.linalg.norm(tip - (tip @ direction) * direction)))
