"""The simulated arm: from six rack positions and a scene to the shape, with the invariants.

- ``kinematic`` physics (free space): the configuration is the rack-space least-squares estimate
  (``configuration_from_racks``); the shape is its unloaded shape (3D Magnus tier, or the planar
  tier for planar scenes). An inconsistent rack set (the sixth condition broken) is not refused:
  the rule is least squares with rigid racks, and what is left is reported as rack strain.
- ``statics_rigid`` / ``statics_elastic``: the loaded statics of the model library with the
  scene's loads, gravity and obstacles (penalty contact).
- ``disks``: the disk-resolved statics (:mod:`dsbeam_control.kinematics.disk_spatial`) of the
  arm at the racks' unloaded configuration, holding the rack lengths of that shape, with the
  scene's loads and gravity lumped at the disks; planar only for a planar scene or a layout
  mirror-symmetric about the bending plane that stays in it, else 3D (twist, an out-of-plane
  bend, load or motion), warm-started from the last solve while the disks stay the same.
"""

import dataclasses

import numpy as np
from dsbeam_control.kinematics import KinematicsError, make_tier
from dsbeam_control.kinematics.configuration import check_configuration
from dsbeam_control.kinematics.disk_design import DiskDesign
from dsbeam_control.kinematics.disk_spatial import SpatialDiskEquilibrium, disk_model
from dsbeam_control.kinematics.loads import PointLoad
from dsbeam_control.kinematics.shape import tip_pose_planar
from dsbeam_control.kinematics.snapshot import ArmSnapshot
from dsbeam_control.kinematics.statics import solve_statics
from dsbeam_control.kinematics.stream import TRACK_REANCHOR, RackStream
from dsbeam_control.kinematics.tiers import tip_pose_streamed

BACKBONE_SAMPLES = 21
_NO_TENSIONS = np.zeros(0)
# Statics convergence on the tip [m]: a hundredth of the contact tolerance and ~1/800 of an
# encoder count (the library's default, 1e-9 m, costs an extra fixed-point iteration per solve).
STATICS_TOL = 1e-7
# Contact penetration and gap allowed at convergence [m]: an eighth of an encoder count. The
# library's 1e-7 m costs a third statics solve per servo step in a moving contact.
CONTACT_TOL = 1e-6


class ArmModel:
    """Evaluates the arm for a scene; keeps the last good snapshot for invalid rack sets."""

    def __init__(self, geometry, scene, tracking=False):
        self.geometry = geometry
        # tracking: evaluated further apart than a servo step (at a state rate below it), so
        # every evaluation converges by chord steps (RackStream.track) instead of taking one.
        self.tracking = tracking
        self.set_scene(scene)

    def set_scene(self, scene):
        """Switch to ``scene`` (already validated)."""
        self.scene = scene
        self.physics, self.physics_reason, self.ignored = scene.choose_physics()
        self._ignored = tuple(self.ignored)
        self.last_good = None
        self._statics = None   # last statics solution: the warm start of the next
        self._disks = None     # (model, state) of the last disks solve: the next one's start
        # The kinematic physics' configuration.
        self._stream = (RackStream(self.geometry, reanchor_step=TRACK_REANCHOR) if self.tracking
                        else RackStream(self.geometry))
        self._shape_tier = make_tier('planar' if scene.planar else 'exact_3d')

    def backbone(self, snapshot):
        """Backbone samples (K, 3) and frames (K, 3, 3) of a snapshot (computed on demand)."""
        if snapshot.backbone is not None:
            return snapshot.backbone, snapshot.frames
        s = np.linspace(0.0, snapshot.x[0], BACKBONE_SAMPLES)
        return self._shape_tier.backbone(self.geometry, snapshot.x, s)

    def _tip_pose(self, x):
        # The shape tier's tip, called directly: the stream hands over checked floats, and the
        # tier's argument handling costs as much as a planar tip here.
        check_configuration(self.geometry, x)
        return tip_pose_planar(x) if self.scene.planar else tip_pose_streamed(x)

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
        # The racks move little between evaluations: the unloaded configuration by one chord
        # step per rack set, or a few to convergence at a state rate (kinematics/stream.py).
        stream = self._stream
        x, residual, vector = stream.track(racks) if self.tracking else stream.update(racks)
        if self.physics == 'kinematic':
            tip_p, tip_r = self._tip_pose(x)
            # The backbone is sampled on demand (visual rate), see backbone().
            return ArmSnapshot(racks, x, tip_p, tip_r, None, None, residual, vector / racks,
                               _NO_TENSIONS, self.physics, self.physics_reason, self._ignored, True,
                               'ok')
        if self.physics == 'disks':
            return self._evaluate_disks(racks, x, residual)
        s = np.linspace(0.0, x[0], BACKBONE_SAMPLES)
        scene = self.scene
        model = 'elastic' if self.physics == 'statics_elastic' else 'rigid'
        contact = scene.contact() if 'obstacles' not in self.ignored else None
        loads = [] if 'loads' in self.ignored else [
            ld for ld in scene.loads if ld['s'] <= x[0]]
        # A load beyond the exposed length acts on the part still behind the guide: say so.
        beyond = tuple('load at s = %.3g m beyond L = %.3g m' % (ld['s'], x[0])
                       for ld in scene.loads if ld['s'] > x[0] and 'loads' not in self.ignored)
        distributed = None if 'gravity' in self.ignored else scene.distributed_load()
        result = solve_statics(self.geometry, racks=racks, loads=loads, racks_model=model,
                               distributed=distributed, contact=contact, initial=self._statics,
                               unloaded=x, tol=STATICS_TOL, contact_tol=CONTACT_TOL)
        self._statics = result
        penetration = contact.max_penetration(result.positions) if contact else 0.0
        return ArmSnapshot(racks, result.linear_part, result.tip_position, result.tip_rotation,
                           result.sample(s), result.sample_frames(s), residual,
                           result.rack_strain, result.tensions, self.physics,
                           self.physics_reason, tuple(self.ignored) + beyond, True, 'ok',
                           penetration)

    # ---------------------------------------------------------------------- disks physics
    def _disk_design(self, x):
        scene = self.scene
        settings = scene.disk_settings()
        settings.pop('bay_buckling', None)
        bend = np.array(x[1:], dtype=float)
        if scene.planar:
            bend[[1, 3]] = 0.0
        # The estimate's rounding out of the y-z plane is not a bend out of it.
        bend[np.abs(bend) < 1e-9] = 0.0
        return DiskDesign.from_geometry(
            self.geometry, length=float(x[0]), a=[bend[0], bend[1]], b=[bend[2], bend[3]],
            racks='elastic' if 'elastic racks' not in self.ignored and scene.racks == 'elastic'
            else 'rigid', **settings)

    def _disk_loads(self, design):
        """The scene's point loads on the exposed arm and gravity lumped at the disks."""
        loads = [] if 'loads' in self.ignored else [
            PointLoad(ld['s'], np.asarray(ld['force'], dtype=float))
            for ld in self.scene.loads if ld['s'] <= design.length]
        weight = None if 'gravity' in self.ignored else self.scene.distributed_load()
        if weight is not None and np.any(weight):
            s = design.stations
            # Each disk carries half of each segment beside it (the guide's half is the guide's).
            share = np.zeros(len(s))
            share[:-1] += np.diff(s) / 2
            share[1:] += np.diff(s) / 2
            loads += [PointLoad(float(sk), weight * w) for sk, w in zip(s[1:], share[1:],
                                                                        strict=True)]
        return loads

    def _evaluate_disks(self, racks, x, residual):
        design = self._disk_design(x)
        loads = self._disk_loads(design)
        # The simulator's shape is the whole motion: a layout that is not mirror-symmetric
        # (the default triangle) moves out of the bending plane too, which only 3D has.
        model, _ = disk_model(design, loads, whole_motion=not self.scene.planar)
        last = self._disks
        initial = None
        if last is not None and type(last[0]) is type(model) and last[0].size == model.size:
            initial = last[1]
        try:
            state = model.solve(loads, initial=initial)
        except KinematicsError:
            if initial is None:
                raise
            state = model.solve(loads)       # too far from the last shape: from the unloaded one
        self._disks = (model, state)
        s = np.linspace(0.0, design.length, BACKBONE_SAMPLES)
        positions = np.stack([np.interp(s, state.s, state.positions[:, k]) for k in range(3)],
                             axis=1)
        rotations = _station_rotations(state)
        nearest = np.clip(np.searchsorted(state.s, s), 0, len(state.s) - 1)
        strain = state.tensions / design.rod_ea if design.racks == 'elastic' else np.zeros(6)
        smallest = float('nan')
        if self.scene.disk_settings().get('bay_buckling'):
            smallest = float(np.min(model.bay_buckling(state)))
        return ArmSnapshot(racks, x, state.positions[-1], rotations[-1], positions,
                           rotations[nearest], residual, strain, state.tensions, self.physics,
                           self.physics_reason, self._ignored, True, 'ok',
                           bay_buckling=smallest)


def _station_rotations(state):
    """Station rotations (K + 1, 3, 3) of a planar or 3D disk equilibrium."""
    if isinstance(state, SpatialDiskEquilibrium):
        return state.rotations
    c, s = np.cos(state.angles), np.sin(state.angles)
    out = np.zeros((len(c), 3, 3))
    # The planar angle turns z towards +y: a rotation about -x.
    out[:, 0, 0] = 1.0
    out[:, 1, 1], out[:, 1, 2] = c, s
    out[:, 2, 1], out[:, 2, 2] = -s, c
    return out
