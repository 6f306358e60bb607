"""The simulated arm: from six rack positions and a scene to the shape, with the invariants.

- ``kinematic`` tier (free space): the configuration is the rack-space least-squares estimate
  (``configuration_from_racks``); the shape is its unloaded shape (3D Magnus tier, or the planar
  tier for planar scenes). An inconsistent rack set (the sixth condition broken) is not refused:
  the rule is least squares with rigid racks, and what is left is reported as rack strain.
- ``statics_rigid`` / ``statics_elastic``: the loaded statics of the model library with the
  scene's loads, gravity and obstacles (penalty contact).
"""

import dataclasses

import numpy as np
from dsbeam_control.kinematics import KinematicsError, configuration_from_racks, make_tier
from dsbeam_control.kinematics.snapshot import ArmSnapshot
from dsbeam_control.kinematics.statics import solve_statics

BACKBONE_SAMPLES = 21


class ArmModel:
    """Evaluates the arm for a scene; keeps the last good snapshot for invalid rack sets."""

    def __init__(self, geometry, scene):
        self.geometry = geometry
        self.set_scene(scene)

    def set_scene(self, scene):
        """Switch to ``scene`` (already validated)."""
        self.scene = scene
        self.tier, self.tier_reason, self.ignored = scene.choose_tier()
        self.last_good = None
        self._statics = None   # last statics solution: the warm start of the next
        self._shape_tier = make_tier('planar' if scene.planar else 'exact_3d')

    def backbone(self, snapshot):
        """Backbone samples (K, 3) and frames (K, 3, 3) of a snapshot (computed on demand)."""
        if snapshot.backbone is not None:
            return snapshot.backbone, snapshot.frames
        s = np.linspace(0.0, snapshot.x[0], BACKBONE_SAMPLES)
        return self._shape_tier.backbone(self.geometry, snapshot.x, s)

    def evaluate(self, racks):
        """Return the snapshot for rack positions ``racks`` (6,).

        An invalid rack set returns the last good snapshot marked invalid, with the reason.
        """
        try:
            snapshot = self._evaluate(np.asarray(racks, dtype=float))
        except (KinematicsError, np.linalg.LinAlgError, FloatingPointError) as exc:
            if self.last_good is None:
                raise
            return dataclasses.replace(self.last_good, valid=False, message=str(exc))
        self.last_good = snapshot
        return snapshot

    def _evaluate(self, racks):
        # Warm start from the last estimate: the racks move little between evaluations.
        initial = self.last_good.x if self.last_good is not None else None
        # tol 1e-8 m: about a thousandth of an encoder count.
        est = configuration_from_racks(self.geometry, racks, nodes=8, initial=initial, tol=1e-8)
        s = np.linspace(0.0, est.x[0], BACKBONE_SAMPLES)
        if self.tier == 'kinematic':
            tip_p, tip_r = self._shape_tier.tip_pose(self.geometry, est.x)
            # The backbone is sampled on demand (visual rate), see backbone().
            return ArmSnapshot(racks, est.x, tip_p, tip_r, None, None, est.residual,
                               est.residual_vector / racks, np.zeros(0), self.tier,
                               self.tier_reason, tuple(self.ignored), True, 'ok')
        scene = self.scene
        model = 'elastic' if self.tier == 'statics_elastic' else 'rigid'
        contact = scene.contact() if 'obstacles' not in self.ignored else None
        loads = [] if 'loads' in self.ignored else [
            ld for ld in scene.loads if ld['s'] <= est.x[0]]
        # A load beyond the exposed length acts on the part still behind the guide: say so.
        beyond = tuple('load at s = %.3g m beyond L = %.3g m' % (ld['s'], est.x[0])
                       for ld in scene.loads if ld['s'] > est.x[0] and 'loads' not in self.ignored)
        distributed = None if 'gravity' in self.ignored else scene.distributed_load()
        result = solve_statics(self.geometry, racks=racks, loads=loads, racks_model=model,
                               distributed=distributed, contact=contact, initial=self._statics)
        self._statics = result
        penetration = contact.max_penetration(result.positions) if contact else 0.0
        return ArmSnapshot(racks, result.linear_part, result.tip_position, result.tip_rotation,
                           result.sample(s), result.sample_frames(s), est.residual,
                           result.rack_strain, result.tensions,
                           self.tier, self.tier_reason, tuple(self.ignored) + beyond, True, 'ok',
                           penetration)
