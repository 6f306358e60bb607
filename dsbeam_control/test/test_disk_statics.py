"""Disk-resolved planar statics: beam theory limits, the elastic tier, buckling, extremes."""

import math

import numpy as np
import pytest
import scipy.linalg
from dsbeam_control.kinematics.disk_design import DesignError, DiskDesign
from dsbeam_control.kinematics.disk_statics import (
    PlanarDiskModel,
    StaticsError,
    bay_matrices,
    pinned_bay_factor,
)
from dsbeam_control.kinematics.loads import PointLoad
from dsbeam_control.kinematics.statics import stiffness as elastic_stiffness
from dsbeam_control.kinematics.validation import KinematicsError
from hypothesis import given, settings
from hypothesis import strategies as st
from kin_helpers import DISK_BASE, DISK_L, PARALLEL

L = DISK_L
BASE = DISK_BASE


def tip_and_centre(design):
    model = PlanarDiskModel(design)
    state = model.solve()
    return (model.stiffness(state, L, [1, 0]), model.stiffness(state, L / 2, [1, 0]))


def test_the_hessian_is_the_derivative_of_the_gradient():
    # Every term (bays, joints with rolling, joint springs, clearance walls, loads, tensions).
    design = DiskDesign.from_mapping(BASE, disk_count=5, hole_clearance=1e-4, a=[-3, 0],
                                     b=[5, 0], rolling_radius=0.002, joint_bending_stiffness=0.01)
    model = PlanarDiskModel(design)
    rng = np.random.default_rng(7)
    x = model.initial_guess() + rng.normal(0, 1e-3, model.size)
    loads = [PointLoad(0.17, np.array([0, 0.3, 0.2]))]
    _, matrix = model.system(x, loads, stage=0.5)
    matrix = matrix.toarray()
    numeric = np.empty_like(matrix)
    for i in range(model.size):
        e = np.zeros(model.size)
        e[i] = 1e-7
        numeric[:, i] = (model.system(x + e, loads, 0.5)[0]
                         - model.system(x - e, loads, 0.5)[0]) / 2e-7
    np.testing.assert_allclose(matrix, matrix.T, atol=1e-9 * np.abs(matrix).max())
    np.testing.assert_allclose(numeric, matrix, atol=1e-5 * np.abs(matrix).max())


def test_free_rod_ends_give_the_cantilever_ratio_one_eighth():
    design = DiskDesign.from_mapping(BASE, rod_ends='free')
    tip, centre = tip_and_centre(design)
    ei = design.total_ei
    assert tip == pytest.approx(3 * ei / L ** 3, rel=0.01)
    assert centre == pytest.approx(24 * ei / L ** 3, rel=0.01)
    assert tip / centre == pytest.approx(1 / 8, rel=0.01)


@pytest.mark.parametrize('racks', ['elastic', 'rigid'])
def test_parallel_racks_alone_give_the_guided_cantilever(racks):
    design = DiskDesign.from_mapping(BASE, layout=PARALLEL, racks=racks)
    tip, _ = tip_and_centre(design)
    assert tip == pytest.approx(12 * design.total_ei / L ** 3, rel=0.01)


@pytest.mark.parametrize('count', [30, 100])
def test_rigid_racks_clamp_the_tip_the_centre_is_clamped_clamped(count):
    design = DiskDesign.from_mapping(BASE, disk_count=count, racks='rigid')
    _, centre = tip_and_centre(design)
    assert centre == pytest.approx(192 * design.total_ei / L ** 3, rel=0.01)


@pytest.mark.parametrize('a, b', [(0.0, 0.0), (-3.0, 0.0), (-5.0, 10.0), (8.0, -20.0)])
def test_many_disks_and_ideal_holes_agree_with_the_elastic_tier(geometry, a, b):
    x = [L, a, 0.0, b, 0.0]
    design = DiskDesign.from_geometry(geometry, length=L, disk_count=30, a=[a, 0], b=[b, 0])
    model = PlanarDiskModel(design)
    state = model.solve()
    for s in (L, L / 2):
        for ours, theirs in (([1, 0], [0, 1, 0]), ([0, 1], [0, 0, 1])):
            reference = elastic_stiffness(geometry, x, s, theirs, 'elastic')
            if math.isinf(reference):
                continue          # the straight arm along its axis: inextensible backbone there
            assert model.stiffness(state, s, ours) == pytest.approx(reference, rel=0.01)


def test_the_unloaded_shape_is_the_configuration():
    design = DiskDesign.from_mapping(BASE, disk_count=60, a=[-5, 0], b=[10, 0])
    model = PlanarDiskModel(design)
    state = model.solve()
    kappa0, kappa1 = 5.0, -10.0
    expected = kappa0 * state.s + kappa1 * state.s ** 2 / 2
    # The disks take the whole turn of a segment at its middle; the tension distribution of the
    # continuous model holds the shape to a small fraction of the tip angle.
    assert np.max(np.abs(state.angles - expected)) < 0.01 * abs(expected[-1])


def test_a_pinned_bay_buckles_at_the_euler_load():
    # The per-bay factor of the elements used, against pi^2 EI / p^2.
    assert pinned_bay_factor(2) == pytest.approx(np.pi ** 2, rel=0.01)
    assert pinned_bay_factor(4) == pytest.approx(np.pi ** 2, rel=1e-3)
    b, g = bay_matrices(3)
    assert np.allclose(b, b.T) and np.allclose(g, g.T)


def negative_eigenvalues(model, state):
    _, matrix = model.system(state.unknowns, state.loads)
    return int(np.sum(scipy.linalg.eigvalsh(matrix.toarray()) < 0))


def test_compressed_rods_buckle_between_the_disks_at_the_euler_load():
    # The convergent racks made longer and the parallel ones shorter: a self-stress (parallel
    # in tension, convergent compressed, no external load, the arm straight). The whole system
    # (not the per-bay formula) loses stability between 0.98 and 1.02 of the convergent bays'
    # Euler load pi^2 EI / c^2 (continuous rods over many equal bays buckle bay by bay as
    # pinned spans, alternating; with ten bays the clamped ends raise it by a few percent).
    design = DiskDesign.from_mapping(BASE, disk_count=30)
    rest = PlanarDiskModel(design)
    chord = design.disk_pitch * math.sqrt(1 + np.sum(design.slopes()[3] ** 2))
    critical = np.pi ** 2 * design.rod_ei / chord ** 2
    flexibility = rest.held_lengths() / design.rod_ea
    counts, compression = [], []
    for factor in (0.5, 0.98, 1.02):
        target = factor * critical * np.array([1, 1, 1, -1, -1, -1])
        model = PlanarDiskModel(design, held_lengths=rest.held_lengths() - flexibility * target)
        state = model.solve()
        assert np.max(np.abs(state.positions[:, 1])) < 1e-9       # it stays straight
        compression.append(-state.tensions[3:].max())
        counts.append(negative_eigenvalues(model, state))
        factors = model.bay_buckling(state)
        assert np.min(factors) == pytest.approx(
            pinned_bay_factor(2) * design.rod_ei / chord ** 2 / compression[-1], rel=1e-3)
    assert compression[1] < 0.985 * critical and compression[2] > 1.015 * critical
    assert counts[0] == counts[1] < counts[2]


@pytest.mark.parametrize('count', [2, 3, 5, 100])
def test_every_disk_count_solves_to_a_finite_stiffness(count):
    tip, centre = tip_and_centre(DiskDesign.from_mapping(BASE, disk_count=count))
    assert 0 < tip < math.inf and 0 < centre < math.inf


def test_clearance_lets_the_middle_yield_the_tip_keeps_its_stiffness():
    stiffness = {}
    for clearance in (0.0, 0.5e-3):         # ideal holes and half the rod diameter
        model = PlanarDiskModel(DiskDesign.from_mapping(BASE, hole_clearance=clearance))
        rest = model.solve()
        for s in (L, L / 2):
            loaded = model.solve([PointLoad(s, np.array([0.0, 0.05, 0.0]))], initial=rest)
            moved = (np.interp(s, loaded.s, loaded.positions[:, 1])
                     - np.interp(s, rest.s, rest.positions[:, 1]))
            stiffness[clearance, s] = 0.05 / moved
            # No rod leaves its hole (the walls' penetration is far below the play).
            assert np.max(np.abs(loaded.hole_offsets)) <= clearance / 2 * 1.001 + 1e-12
    assert stiffness[0.5e-3, L] == pytest.approx(stiffness[0.0, L], rel=0.05)
    assert stiffness[0.5e-3, L / 2] < 0.8 * stiffness[0.0, L / 2]


def test_the_strongest_bend_and_a_large_load_solve_or_refuse():
    # rho |u| = 0.36 at the tip: the default arm's strongest allowed bend.
    model = PlanarDiskModel(DiskDesign.from_mapping(BASE, a=[-30.0, 0.0]))
    state = model.solve()
    assert state.tip_angle == pytest.approx(30.0 * L, rel=0.01)
    assert 0 < model.stiffness(state, L, [1, 0]) < math.inf
    # Free rods: even 500 N at the tip is an elastica the disks allow (no joint turns past
    # where its disks touch); held racks and 500 N at the middle fold it: refused, and why.
    free = PlanarDiskModel(DiskDesign.from_mapping(BASE, rod_ends='free'))
    bent = free.solve([PointLoad(L, np.array([0.0, 500.0, 0.0]))])
    assert bent.tip_angle == pytest.approx(np.pi / 2, abs=1e-3)
    held = PlanarDiskModel(DiskDesign.from_mapping(BASE))
    with pytest.raises(StaticsError, match='applied only up to'):
        held.solve([PointLoad(L / 2, np.array([0.0, 500.0, 0.0]))])


def test_stiffness_ratio_does_not_depend_on_the_modulus():
    ratios = []
    for modulus in (7.5e10, 7.5e7):
        tip, centre = tip_and_centre(DiskDesign.from_mapping(BASE, disk_count=12,
                                                             rod_modulus=modulus))
        ratios.append(tip / centre)
    assert ratios[0] == pytest.approx(ratios[1], rel=1e-6)


@settings(max_examples=12, deadline=None)
@given(count=st.integers(2, 25), offset=st.floats(2e-3, 0.02), diameter=st.floats(4e-4, 2e-3),
       bend=st.floats(-15.0, 15.0))
def test_compliance_is_symmetric_and_positive(count, offset, diameter, bend):
    # A planar prototype-like triad pair (mirror-symmetric about the y-z plane).
    layout = []
    for x in (-0.005, 0.005):
        layout += [{'proximal': [x, offset], 'distal': [x, offset]},
                   {'proximal': [x, -offset], 'distal': [x, -offset]},
                   {'proximal': [x, offset], 'distal': [x, -offset]}]
    design = DiskDesign.from_mapping(length=L, body_length=L, disk_count=count, layout=layout,
                                     rod_diameter=diameter, a=[bend, 0])
    model = PlanarDiskModel(design)
    state = model.solve()
    c = model.compliance(state, [L, L / 2])
    for block in c:
        np.testing.assert_allclose(block, block.T, atol=1e-9 * np.abs(block).max())
        assert np.all(np.linalg.eigvalsh((block + block.T) / 2) > -1e-9 * np.abs(block).max())


@pytest.mark.parametrize('params, message', [
    ({'disk_count': 0}, 'disk_count'),
    ({'disk_count': 2.5}, 'integer'),
    ({'length': 0.5, 'body_length': 0.4}, 'must not exceed body_length'),
    ({'disk_pitch': 0.5}, 'distal disk'),
    ({'disk_count': 10, 'disk_pitch': 0.01}, 'not both'),
    ({'hole_clearance': 2e-3}, 'below the rod diameter'),
    ({'rod_diameter': float('nan')}, 'outside the allowed range'),
    ({'racks': 'stiff'}, 'racks must be one of'),
    ({'layout': []}, 'layout must be'),
    ({'layout': [{'proximal': [0, 0]}]}, 'layout rod 0'),
    ({'layout': [{'proximal': [0, 0], 'distal': [0, 0], 'held': 'yes'}]}, 'held must be'),
    ({'spacing': 1}, 'unknown design parameter'),
    ({'joint_torsion_stiffness': -1.0}, 'joint_torsion_stiffness'),
    ({'statics': 'spatial'}, 'statics must be one of'),
    ({'a': [1]}, 'list of 2 numbers'),
    ({'rolling_radius': 0.01, 'disk_count': 30}, 'half the disk pitch'),
])
def test_bad_designs_are_refused_by_name(params, message):
    with pytest.raises(DesignError, match=message):
        DiskDesign.from_mapping(dict(length=L, body_length=0.4), **params)


def test_the_planar_model_refuses_what_it_does_not_model():
    with pytest.raises(KinematicsError, match='needs the 3D model: the unloaded shape bends'):
        PlanarDiskModel(DiskDesign.from_mapping(BASE, a=[0.0, 2.0]))
    with pytest.raises(KinematicsError, match='needs the 3D model: the joints twist'):
        PlanarDiskModel(DiskDesign.from_mapping(BASE, joint_torsion_stiffness=1.0))
    model = PlanarDiskModel(DiskDesign.from_mapping(BASE, disk_count=5))
    with pytest.raises(KinematicsError, match='fx'):
        model.solve([PointLoad(L, np.array([0.1, 0.0, 0.0]))])
    with pytest.raises(KinematicsError, match='outside the arm'):
        model.solve([{'s': 0.5, 'force': [0, 1, 0]}])
    with pytest.raises(KinematicsError, match='compliance points'):
        model.compliance(model.solve(), [0.4])
    with pytest.raises(KinematicsError, match='held rods'):
        PlanarDiskModel(DiskDesign.from_mapping(BASE, rod_ends='free', a=[-2, 0])).solve()
