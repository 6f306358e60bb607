"""The live view's scene: the geometry it draws, against the kinematics it comes from."""

import numpy as np
import pytest
from dsbeam_control.kinematics import ArmGeometry, make_tier
from dsbeam_control.view.scene import ArmScene, ArmView


def _view(x, goal=None):
    g = ArmGeometry.default()
    position, rotation = make_tier('exact_3d').tip_pose(g, np.asarray(x, dtype=float))
    line = np.array([0.3, -0.1, 1.0]) / np.linalg.norm([0.3, -0.1, 1.0])
    return ArmView(x=np.asarray(x, dtype=float), tip_position=position, tip_rotation=rotation,
                   mean_angle_line=line, stamp_ns=1_700_000_000_123_456_789, goal=goal)


@pytest.mark.parametrize('x', [[0.2, 0, 0, 0, 0], [0.3, 0.5, 8.0, -4.0, 3.0],
                               [0.05, 0, 0.9 * ArmGeometry.default().max_curvature, 0, 0]])
def test_the_drawn_shapes_follow_the_model(x):
    scene = ArmScene(ArmGeometry.default())
    view = _view(x)
    shapes = scene.shapes(view)
    np.testing.assert_allclose(shapes['backbone'][-1], view.tip_position, atol=1e-9)
    assert shapes['racks'].shape == (6, scene.samples, 3)
    assert shapes['disks'][0] == 0 and shapes['disks'][-1] == scene.samples - 1
    foot, tip = shapes['offset']
    direction = view.mean_angle_line
    np.testing.assert_allclose(np.cross(foot, direction), 0.0, atol=1e-15)   # on the line
    assert abs((tip - foot) @ direction) < 1e-12                             # and normal to it
    update = scene.update(view)
    assert update is not None


def test_a_goal_is_drawn_only_when_given_and_bad_settings_are_refused():
    scene = ArmScene(ArmGeometry.default())
    assert scene.update(_view([0.2, 0, 0, 0, 0], goal=([0.0, 0.0, 0.2], [0.0, 0.0, 1.0])))
    for samples, pitch in ((1, 0.01), (10, 0.0), (10, float('nan'))):
        with pytest.raises(ValueError, match='samples'):
            ArmScene(ArmGeometry.default(), samples=samples, disk_pitch=pitch)


def test_the_shipped_foxglove_layout_shows_the_view_s_channels():
    import json
    import os
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config',
                        'foxglove_layout.json')
    with open(path, encoding='utf-8') as f:
        layout = json.load(f)
    panel = layout['configById'][layout['layout']['first']]
    assert panel['followTf'] == 'dsbeam_base'
    assert {'/arm_scene', '/sim_node/markers'} <= set(panel['topics'])
