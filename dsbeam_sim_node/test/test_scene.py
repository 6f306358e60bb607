"""Scenes: the shipped examples, the auto physics choice, overrides, malformed scenes by line."""

import os

import numpy as np
import pytest
from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
from dsbeam_sim_node.arm_model import ArmModel
from dsbeam_sim_node.scene import SceneError, load_scene_file, parse_scene
from hypothesis import given, settings
from hypothesis import strategies as st

SCENES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'scenes')
GEOMETRY = ArmGeometry.default()


EXAMPLES = [('free_space', 'kinematic'), ('mid_span_push', 'statics_rigid'),
            ('wrap_obstacle', 'statics_rigid'), ('box_wall', 'statics_rigid')]


def test_every_shipped_scene_is_an_example():
    shipped = {f[:-5] for f in os.listdir(SCENES) if f.endswith('.yaml')}
    assert shipped == {name for name, _ in EXAMPLES}


@pytest.mark.parametrize('name,tier', EXAMPLES)
def test_every_example_scene_runs_with_the_documented_physics(name, tier):
    scene = load_scene_file(os.path.join(SCENES, name + '.yaml'))
    assert scene.choose_physics()[0] == tier
    model = ArmModel(GEOMETRY, scene)
    # Bends away from the wrap scene's post (at +x): a backbone that starts deep inside an
    # obstacle has no single contact solution.
    for x in ([0.2, 0, 0, 0, 0], [0.25, 0, -3.0, 0, 0], [GEOMETRY.length_max, 0, 0, 0, 0]):
        snap = model.evaluate(rack_lengths_exact(GEOMETRY, x))
        backbone, frames = model.backbone(snap)
        assert snap.valid and snap.tier == tier and np.all(np.isfinite(backbone))


def test_mid_span_push_yields_in_the_middle_and_holds_the_tip():
    racks = rack_lengths_exact(GEOMETRY, [0.2, 0, 0, 0, 0])
    free_model = ArmModel(GEOMETRY, parse_scene(''))
    free = free_model.evaluate(racks)
    push = ArmModel(GEOMETRY, load_scene_file(os.path.join(SCENES, 'mid_span_push.yaml')))
    snap = push.evaluate(racks)
    middle = np.linalg.norm(snap.backbone[10] - free_model.backbone(free)[0][10])
    tip = np.linalg.norm(snap.tip_position - free.tip_position)
    assert middle > 1e-3 and tip < 0.05 * middle
    assert abs(snap.tip_rotation[:, 2] @ free.tip_rotation[:, 2] - 1) < 1e-9


@pytest.mark.parametrize('name', ['wrap_obstacle', 'box_wall'])
def test_wrap_obstacle_pushes_the_middle_out_of_the_post(name):
    racks = rack_lengths_exact(GEOMETRY, [0.2, 0, 0, 0, 0])
    snap = ArmModel(GEOMETRY, load_scene_file(os.path.join(SCENES, name + '.yaml'))
                    ).evaluate(racks)
    # The straight arm would overlap the post by 4 mm; in contact its surface just touches.
    assert snap.penetration < 1e-6
    assert snap.backbone[10, 0] < -3e-3
    assert np.linalg.norm(snap.tip_position - [0, 0, 0.2]) < 1e-3


@pytest.mark.parametrize('key', ['physics', 'tier'])
def test_auto_physics_and_explicit_overrides(key):
    assert parse_scene('gravity: {enabled: true}').choose_physics()[0] == 'statics_rigid'
    assert parse_scene('racks: elastic').choose_physics()[0] == 'statics_elastic'
    physics, reason, ignored = parse_scene(
        'loads: [{s: 0.1, force: [1, 0, 0]}]\n%s: kinematic' % key).choose_physics()
    assert physics == 'kinematic' and reason == 'requested by the scene' and ignored == ['loads']
    physics, _, ignored = parse_scene('racks: elastic\n%s: statics_rigid' % key).choose_physics()
    assert ignored == ['elastic racks']
    scene = parse_scene('loads: [{s: 0.1, force: [1, 0, 0]}]\n%s: kinematic' % key)
    snap = ArmModel(GEOMETRY, scene).evaluate(rack_lengths_exact(GEOMETRY, [0.2, 0, 0, 0, 0]))
    assert snap.ignored == ('loads',)


def test_load_beyond_the_exposed_length_is_reported_not_dropped():
    scene = parse_scene('loads: [{s: 0.3, force: [1, 0, 0]}]')
    snap = ArmModel(GEOMETRY, scene).evaluate(rack_lengths_exact(GEOMETRY, [0.2, 0, 0, 0, 0]))
    assert any('beyond L' in item for item in snap.ignored)


@pytest.mark.parametrize('text,line,reason', [
    ('name: x\nfoo: 1\n', 2, 'unknown key'),
    ('loads:\n  - {s: 0.1, force: [1, 0]}\n', 2, 'list of 3 finite numbers'),
    ('loads:\n  - {s: -1, force: [1, 0, 0]}\n', 2, 'outside'),
    ('obstacles:\n  - {type: sphere, center: [0, 0, 0]}\n', 2, 'exactly the keys'),
    ('obstacles:\n  - {type: plane, point: [0, 0, 0], normal: [0, 0, 0]}\n', 2, 'non-zero'),
    ('racks: rubber\n', 1, 'rigid or elastic'),
    ('tier: fastest\n', 1, 'tier must be'),
    ('physics: fastest\n', 1,
     'physics must be auto, kinematic, statics_rigid, statics_elastic or disks'),
    ('name: x\nphysics: auto\ntier: auto\n', 3, 'not both'),
    ('obstacles:\n  - {type: box, center: [0, 0, 0]}\n', 2, 'optional: rotation'),
    ('obstacles:\n  - {type: box, center: [0, 0, 0], size: [0.1, 0, 0.1]}\n', 2,
     'size[1] = 0.0 is outside'),
    ('obstacles:\n  - {type: box, center: [0, 0, 0], size: [1, 1, 1], rotation: [0, 9, 0]}\n',
     2, 'rotation[1] = 9.0 is outside'),
    ('obstacles:\n  - {type: wall, point: [0, 0, 0]}\n', 2,
     'needs type box, cylinder, plane or sphere'),
    ('planar: maybe\n', 1, 'true or false'),
    ('disks: [1]\n', 1, 'disks must be a mapping'),
    ('disks:\n  rod_diameter: 0.002\n', 2, "unknown disks key 'rod_diameter'"),
    ('disks:\n  hole_clearance: -1\n', 2, 'hole_clearance = -1.0 is outside'),
    ('disks:\n  bay_buckling: 1\n', 2, 'true or false'),
    ('disks:\n  statics: 2d\n', 2, 'statics must be one of'),
    ('loads: [\n', 2, 'not valid YAML'),
    ('- 1\n- 2\n', 1, 'mapping'),
])
def test_malformed_scenes_name_the_line_and_reason(text, line, reason):
    with pytest.raises(SceneError) as err:
        parse_scene(text)
    assert 'line %d' % line in str(err.value) and reason in str(err.value)


def test_a_box_with_and_without_its_rotation():
    plain = parse_scene('obstacles: [{type: box, center: [0, 0, 0.1], size: [0.1, 0.2, 0.3]}]')
    turned = parse_scene('obstacles: [{type: box, center: [0, 0, 0.1], size: [0.1, 0.2, 0.3],'
                         ' rotation: [0, 0, 1.5707963267948966]}]')
    np.testing.assert_allclose(plain.obstacles[0].rotation, 0.0)
    # A quarter turn about z swaps the box's x and y extents in the base frame.
    point = np.array([[0.0, 0.12, 0.1]])
    assert plain.obstacles[0].signed_distance(point)[0][0] == pytest.approx(0.02)
    assert turned.obstacles[0].signed_distance(point)[0][0] == pytest.approx(0.07)
    assert plain.obstacles[0].fields() == {'type': 'box', 'center': [0, 0, 0.1],
                                           'size': [0.1, 0.2, 0.3], 'rotation': [0, 0, 0]}


def test_unreadable_scene_file(tmp_path):
    with pytest.raises(SceneError, match='cannot read scene file'):
        load_scene_file(str(tmp_path / 'missing.yaml'))


# ------------------------------------------------------------------ hostile scenes (issue 10)
@pytest.mark.parametrize('text, reason', [
    ('{1: 2, name: x}\n', 'keys must be text'),
    ('contact_stiffness: %s\n' % ('9' * 400), 'out of range'),
    ('obstacles: [{type: [sphere], center: [0, 0, 0], radius: 0.1}]\n', 'needs type'),
    ('loads: ' + '[' * 5000 + ']' * 5000 + '\n', 'nested too deeply'),
    ('name: [1, 2]\n', 'name must be text'),
    ('racks: [rigid]\n', 'racks must be rigid or elastic'),
    ('tier: {a: 1}\n', 'tier must be auto'),
    ('loads: [{s: 0.1, force: [1e400, 0, 0]}]\n', 'finite'),
    ('obstacles: [{type: plane, point: [0, 0, 0], normal: [1e300, 1e300, 1e300]}]\n', None),
    ('a: &x [1]\n' + ''.join('%s: &%s [*%s, *%s, *%s, *%s, *%s, *%s, *%s, *%s]\n' % (
        c, c, p, p, p, p, p, p, p, p) for p, c in zip('xbcdefgh', 'bcdefghi', strict=True)),
     'values'),
])
def test_hostile_scene_texts_are_refused_with_the_reason(text, reason):
    if reason is None:     # a huge but good normal is a direction
        scene = parse_scene(text)
        np.testing.assert_allclose(np.linalg.norm(scene.obstacles[0].normal), 1.0, rtol=1e-12)
        return
    with pytest.raises(SceneError, match=reason):
        parse_scene(text)


def test_scene_files_that_must_not_be_read(tmp_path):
    big = tmp_path / 'big.yaml'
    big.write_text('name: x\n' + '# padding\n' * 1_100_000)
    binary = tmp_path / 'bin.yaml'
    binary.write_bytes(b'name: \xff\xfe\n')
    for path, reason in (('/dev/zero', 'not a regular file'), (str(big), 'at most'),
                         (str(binary), 'not UTF-8'), (str(tmp_path), 'regular file|directory'),
                         (str(tmp_path / 'none.yaml'), 'No such file')):
        with pytest.raises(SceneError, match=reason):
            load_scene_file(path)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(text=st.text(max_size=200) | st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=5)),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.sampled_from(
        ['name', 'loads', 'obstacles', 'type', 'center', 'radius', 's', 'force', 'racks',
         'tier', 'physics', 'gravity', 'vector', 'planar', 'size', 'rotation', 'box']), c,
        max_size=4), max_leaves=20).map(str))
def test_any_text_is_a_scene_or_a_scene_error(text):
    try:
        parse_scene(text)
    except SceneError as exc:
        assert str(exc)


def test_a_disks_section_chooses_the_disks_physics_and_says_why():
    physics, reason, ignored = parse_scene('disks: {hole_clearance: 2.0e-4}').choose_physics()
    assert physics == 'disks' and reason == 'auto: hole clearance need disks' and not ignored
    physics, reason, ignored = parse_scene(
        'disks: {joint_torsion_stiffness: 1, bay_buckling: true}\n'
        'obstacles: [{type: sphere, center: [0.1, 0, 0.1], radius: 0.01}]').choose_physics()
    assert physics == 'disks' and 'joint twist, bay buckling need disks' in reason
    assert ignored == ['obstacles'] and 'do not model obstacles' in reason
    assert parse_scene('disks: {}').choose_physics()[:2] == ('disks',
                                                             'auto: resolved disks need disks')
    assert parse_scene('disks: {}\nphysics: statics_elastic').choose_physics()[2] == ['disks']
    assert parse_scene('racks: elastic\nphysics: disks').choose_physics()[2] == []


@pytest.mark.parametrize('text', ['loads: [{s: 0.1, force: [0.0, 0.5, 0.0]}]',
                                  'gravity: {enabled: true, vector: [9.81, 0, 0]}'])
def test_the_disks_physics_moves_the_arm_as_the_elastic_statics(text):
    # Many disks, ideal holes: the disk-resolved arm is the continuous one (within 2 %).
    racks = rack_lengths_exact(GEOMETRY, [0.2, 0, 0, 0, 0])
    free = ArmModel(GEOMETRY, parse_scene('')).evaluate(racks)
    moved = {}
    for physics in ('statics_elastic', 'disks'):
        snap = ArmModel(GEOMETRY, parse_scene(text + '\nracks: elastic\nphysics: ' + physics)
                        ).evaluate(racks)
        assert snap.valid and snap.tier == physics
        moved[physics] = snap.backbone[10] - free_backbone(free)[10]
    np.testing.assert_allclose(moved['disks'], moved['statics_elastic'],
                               atol=0.02 * np.linalg.norm(moved['statics_elastic']))


def test_the_disks_physics_follows_moving_racks_and_reports_buckling():
    model = ArmModel(GEOMETRY, parse_scene(
        'loads: [{s: 0.1, force: [0.0, 2.0, 0.0]}]\ndisks: {bay_buckling: true}'))
    for length in (0.2, 0.203, 0.206):            # warm starts along an extension
        snap = model.evaluate(rack_lengths_exact(GEOMETRY, [length, 0, 0, 0, 0]))
        assert snap.valid and snap.tier == 'disks'
        assert snap.tip_position[2] == pytest.approx(length, abs=1e-3)
        assert 1.0 < snap.bay_buckling < np.inf        # a rack is compressed by the push


def free_backbone(snapshot):
    return ArmModel(GEOMETRY, parse_scene('')).backbone(snapshot)[0]
