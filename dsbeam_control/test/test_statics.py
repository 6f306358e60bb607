"""Loaded statics: zero load, cantilever stiffness, distal stability, extremes, refusals."""

import numpy as np
import pytest
from dsbeam_control.kinematics import KinematicsError, make_tier, rack_lengths_exact
from dsbeam_control.kinematics.contact import PointContact
from dsbeam_control.kinematics.obstacles import Cylinder, Sphere
from dsbeam_control.kinematics.so3 import rotation_angle_between
from dsbeam_control.kinematics.statics import StaticsError, solve_statics, stiffness

STRAIGHT = np.array([0.3, 0.0, 0.0, 0.0, 0.0])
CURVED = np.array([0.3, 0.0, 5.0, 0.0, 0.0])


@pytest.mark.parametrize('model', ['rigid', 'elastic', 'free'])
@pytest.mark.parametrize('x', [STRAIGHT, CURVED, np.array([0.25, 4.0, -3.0, 10.0, 12.0])])
def test_zero_load_is_the_configuration(geometry, model, x):
    result = solve_statics(geometry, configuration=x, racks_model=model)
    p, rot = make_tier('exact_3d').tip_pose(geometry, x)
    np.testing.assert_allclose(result.tip_position, p, atol=1e-9)
    assert rotation_angle_between(result.tip_rotation, rot) < 1e-8
    assert np.all(np.isfinite(result.tensions))
    if model == 'elastic':
        # The strain of elastic racks is the elastic one, T / (E A), pretension included.
        ea = geometry.rack_youngs_modulus * geometry.rack_area
        np.testing.assert_allclose(result.rack_strain, result.tensions / ea, atol=1e-9)
    else:
        assert np.max(np.abs(result.rack_strain)) < 1e-9


def test_free_cantilever_matches_beam_theory(geometry):
    length, ei = STRAIGHT[0], geometry.ei
    tip = stiffness(geometry, STRAIGHT, length, [1, 0, 0], 'free')
    centre = stiffness(geometry, STRAIGHT, length / 2, [0, 1, 0], 'free')
    assert tip == pytest.approx(3 * ei / length ** 3, rel=0.01)
    assert centre == pytest.approx(24 * ei / length ** 3, rel=0.01)
    assert tip / centre == pytest.approx(1 / 8, rel=0.01)


def test_distal_stability_under_a_growing_mid_span_push(geometry):
    # Racks held, the paper's experiment: the middle yields, the tip keeps its angle and line.
    base = solve_statics(geometry, configuration=CURVED, racks_model='rigid')
    mid0 = base.sample([0.15])[0]
    tip_dir0 = base.tip_rotation[:, 2]
    # Mean-angle line: through the base, direction of the mean angle U - V/L = a L / 2 (planar).
    mean_angle = CURVED[2] * CURVED[0] / 2
    line = np.array([np.sin(mean_angle), 0.0, np.cos(mean_angle)])
    previous_mid = 0.0
    for force in (0.5, 1.0, 2.0, 4.0, 8.0):
        loaded = solve_statics(geometry, configuration=CURVED, racks_model='rigid',
                               loads=[{'s': 0.15, 'force': [force, 0, 0]}])
        mid_move = np.linalg.norm(loaded.sample([0.15])[0] - mid0)
        tip_turn = np.arccos(np.clip(loaded.tip_rotation[:, 2] @ tip_dir0, -1, 1))
        tip = loaded.tip_position
        off_line = np.linalg.norm(tip - (tip @ line) * line)
        assert mid_move > previous_mid  # the middle keeps yielding
        previous_mid = mid_move
        # Bounds: the tip angle changes by less than 2e-5 rad (U is held by the parallel racks;
        # what moves it is the least-squares share of the broken sixth condition), and the tip
        # leaves its line by less than 1 % of the midpoint's motion.
        assert tip_turn < 2e-5
        assert off_line < 0.01 * mid_move
    assert previous_mid > 0.03  # 8 N moves the middle by more than 3 cm


def test_elastic_racks_give_finite_tip_stiffness_far_above_the_cantilever(geometry):
    tip = stiffness(geometry, STRAIGHT, 0.3, [1, 0, 0], 'elastic')
    centre = stiffness(geometry, STRAIGHT, 0.15, [1, 0, 0], 'elastic')
    free_tip = stiffness(geometry, STRAIGHT, 0.3, [1, 0, 0], 'free')
    assert np.isfinite(tip) and tip > 50 * free_tip
    assert tip / centre > 1.0  # the distal end is stiffer than the middle (cantilever: 1/8)
    # Rigid racks lock the tip to first order: unbounded stiffness in this tier.
    assert stiffness(geometry, STRAIGHT, 0.3, [1, 0, 0], 'rigid') > 1e6


def test_load_at_the_guide_and_at_the_tip(geometry):
    base = solve_statics(geometry, configuration=STRAIGHT, racks_model='free')
    at_guide = solve_statics(geometry, configuration=STRAIGHT, racks_model='free',
                             loads=[{'s': 0.0, 'force': [5, 0, 0]}])
    np.testing.assert_allclose(at_guide.positions, base.positions, atol=1e-15)
    at_tip = solve_statics(geometry, configuration=STRAIGHT, racks_model='elastic',
                           loads=[{'s': 0.3, 'force': [0.5, 0, 0]}])
    assert at_tip.tip_position[0] > 0 and np.all(np.isfinite(at_tip.positions))


def test_extreme_configurations_and_huge_loads(geometry):
    for x in ([geometry.length_min, 0, 0, 0, 0], [geometry.length_max, 0, 0, 0, 0],
              [geometry.length_max, 0, geometry.max_curvature * 0.99, 0, 0]):
        result = solve_statics(geometry, configuration=x, racks_model='rigid',
                               loads=[{'s': x[0] / 2, 'force': [0.2, 0.1, 0]}])
        assert np.all(np.isfinite(result.positions))
    with pytest.raises(StaticsError, match='reduce the load|too large'):
        solve_statics(geometry, configuration=STRAIGHT, racks_model='rigid',
                      loads=[{'s': 0.15, 'force': [1e4, 0, 0]}])


@pytest.mark.parametrize('kwargs,match', [
    ({'racks_model': 'soft'}, 'racks_model must be one of'),
    ({'loads': [{'s': 0.5, 'force': [1, 0, 0]}]}, 'outside the arm'),
    ({'loads': [{'s': -0.1, 'force': [1, 0, 0]}]}, 'outside the arm'),
    ({'loads': [{'s': 0.1, 'force': [1, 0]}]}, r'shape \(3,\)'),
    ({'loads': [{'s': 0.1, 'force': [float('nan'), 0, 0]}]}, 'finite'),
    ({'loads': [{'s': 0.1}]}, 'exactly the keys'),
    ({'loads': [[0.1, 1, 0, 0]]}, 'must be'),
    ({'steps': 2}, 'steps'),
])
def test_bad_statics_input(geometry, kwargs, match):
    with pytest.raises(KinematicsError, match=match):
        solve_statics(geometry, configuration=STRAIGHT, **kwargs)


def test_needs_exactly_one_of_racks_and_configuration(geometry):
    with pytest.raises(KinematicsError, match='exactly one'):
        solve_statics(geometry)
    with pytest.raises(KinematicsError, match='exactly one'):
        solve_statics(geometry, racks=[0.3] * 6, configuration=STRAIGHT)


# Two cases of the cold-start benchmark (benchmarks/statics_cold_benchmark.py, seed 2026) that
# the contact iteration used to refuse though they have a solution: a post whose first secant
# force bent the arm past its limit (refused: "bends the arm past its limit"), and a sphere
# whose contact point slid over a strongly bent arm for more rounds than were allowed.
_CONTACT_CASES = {
    'post': ([0.3341186249934988, -19.425174789573713, 26.749114711676718, 105.98541800211846,
              -138.90045974228], [0.10389368048098747, 0.06011932153560594, -0.15644584654624039],
             [0.13540597008959052, -0.9548290426614436, -0.2645122351694303],
             [0.7637459585947198, -0.06947785397199618, 0.6417670438232855],
             0.012523660319335678, 0.002963896032406516),
    'sphere': ([0.13264425585890052, 10.040931270354518, -24.671341474257744, -75.15455710584003,
                203.86512993612362], [-0.060128860365509074, -0.025359529128022053,
                                      0.04993045965619998],
               [0.3667673306756574, -0.7771525604151027, 0.5113859823942216], None,
               0.025951254837432058, 0.006919875574884239),
}


def _pushed_obstacle(kind, point, normal, axis, radius, depth):
    centre = np.array(point) + np.array(normal) * (0.015 + radius - depth)
    return (Sphere(centre, radius) if kind == 'sphere'
            else Cylinder(centre, np.array(axis), radius))


@pytest.mark.parametrize('kind', sorted(_CONTACT_CASES))
def test_contact_cases_that_were_refused_solve_cold_and_agree_with_a_ramp(geometry, kind):
    x, point, normal, axis, radius, depth = _CONTACT_CASES[kind]
    q = rack_lengths_exact(geometry, x)

    def solve(fraction, initial=None):
        contact = PointContact([_pushed_obstacle(kind, point, normal, axis, radius,
                                                 fraction * depth)], 100.0, 0.015)
        return solve_statics(geometry, racks=q, unloaded=x, contact=contact, initial=initial), (
            contact)
    cold, contact = solve(1.0)
    assert cold.contact_forces[0] > 0
    assert contact.max_penetration(cold.positions) < 1e-5
    ramped = None
    for k in range(1, 21):       # the push ramped up, every solve warm-started
        ramped, _ = solve(k / 20, ramped)
    # The same equilibrium: a contact point is a node of the 64-step grid (5 mm apart here),
    # so solutions reached from different sides may press at neighbouring points; the tips
    # then differ by about 1e-5 m (sim benchmark: warm-started contact streams against cold
    # solves), about one and a half encoder counts (7.7 um each).
    np.testing.assert_allclose(cold.tip_position, ramped.tip_position, atol=2e-5)
    assert cold.contact_forces[0] == pytest.approx(ramped.contact_forces[0], rel=2e-2)
