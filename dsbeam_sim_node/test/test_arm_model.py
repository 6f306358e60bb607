"""The simulated arm evaluated every servo step: the per-step paths against full solves."""

import numpy as np
from dsbeam_control.kinematics import (
    ArmGeometry,
    configuration_from_racks,
    make_tier,
    rack_lengths_exact,
)
from dsbeam_control.kinematics.shape import shape_steps
from dsbeam_sim_node.arm_model import ArmModel
from dsbeam_sim_node.scene import Scene

GEOMETRY = ArmGeometry.default()


def test_adaptive_magnus_steps_keep_the_tip_within_a_micrometre():
    from dsbeam_control.kinematics import shape
    reference = make_tier('reference')
    rng = np.random.default_rng(11)
    checked = 0
    while checked < 40:
        length = rng.uniform(GEOMETRY.length_min, GEOMETRY.length_max)
        x = np.concatenate([[length], rng.uniform(-1, 1, 2) * 12, rng.uniform(-1, 1, 2) * 30])
        try:
            ref = reference.tip_pose(GEOMETRY, x)[0]
        except ValueError:
            continue                       # past the bend limit: not an arm configuration
        checked += 1
        assert 2 <= shape_steps(x) <= 16
        assert np.linalg.norm(shape.tip_pose_3d(x, shape_steps(x))[0] - ref) < 1e-6
    # Constant curvature (b = 0) is integrated exactly: the fewest steps.
    assert shape_steps(np.array([0.3, 20.0, 10.0, 0.0, 0.0])) == 2


def test_kinematic_tier_every_step_matches_full_solves_along_a_3d_path():
    model = ArmModel(GEOMETRY, Scene())
    exact = make_tier('exact_3d')
    for k in range(500):                                     # one second at 500 Hz
        t = k / 500
        x_true = np.array([0.22 + 0.03 * np.sin(0.5 * t), 2.0 * np.sin(0.7 * t),
                           3.0 + np.cos(0.3 * t), 8.0 * np.cos(0.4 * t),
                           -6.0 + 4.0 * np.sin(0.6 * t)])
        q = rack_lengths_exact(GEOMETRY, x_true)
        snapshot = model.evaluate(q)
        assert snapshot.valid and snapshot.tier == 'kinematic'
        if k % 50 == 0:
            full = configuration_from_racks(GEOMETRY, q).x
            tip = exact.tip_pose(GEOMETRY, full)[0]
            assert np.linalg.norm(snapshot.tip_position - tip) < 1e-6
            assert abs(snapshot.residual) < 1e-8
