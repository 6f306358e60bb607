"""Disk-resolved 3D statics: the planar model in its plane, the elastic tier in both planes.

Beam-theory limits, twist, the 6x6 compliance, clearance, extremes.
"""

import math

import numpy as np
import pytest
from dsbeam_control.kinematics.disk_design import DiskDesign, needs_3d
from dsbeam_control.kinematics.disk_spatial import SpatialDiskModel
from dsbeam_control.kinematics.disk_statics import PlanarDiskModel, StaticsError
from dsbeam_control.kinematics.loads import PointLoad
from dsbeam_control.kinematics.statics import solve_statics
from dsbeam_control.kinematics.statics import stiffness as elastic_stiffness
from dsbeam_control.kinematics.validation import KinematicsError
from kin_helpers import DISK_BASE, DISK_L, PARALLEL, PARALLEL_ANGLES, rods_on_a_circle

L = DISK_L
BASE = DISK_BASE
X, Y = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]


def solved(design):
    model = SpatialDiskModel(design)
    return model, model.solve()


def test_the_hessian_is_the_derivative_of_the_gradient():
    # Every term: bays, rolling joints with twist, joint springs, rod torsion, clearance walls,
    # an out-of-plane load, tensions; about a bent 3D state (the rotations R0 not identity).
    design = DiskDesign.from_mapping(BASE, disk_count=4, hole_clearance=1e-4, a=[-3, 2],
                                     b=[5, -4], rolling_radius=0.002,
                                     joint_bending_stiffness=0.01, joint_torsion_stiffness=0.5)
    model = SpatialDiskModel(design)
    rng = np.random.default_rng(11)
    x = model.initial_guess()
    moving = np.ones(len(x), dtype=bool)
    moving[model.i_phi[1:].ravel()] = False     # the increments are zero where terms are taken
    moving[model.size:] = False                 # the rotations R0 are not unknowns
    x[moving] += rng.normal(0, 1e-3, int(moving.sum()))
    loads = [PointLoad(0.17, np.array([0.2, 0.3, 0.1]))]
    _, matrix = model.system(x, loads, stage=0.5)
    matrix = matrix.toarray()
    numeric = np.empty_like(matrix)
    for i in range(model.size):
        e = np.zeros(len(x))
        e[i] = 1e-7
        numeric[:, i] = (model.system(x + e, loads, 0.5)[0]
                         - model.system(x - e, loads, 0.5)[0]) / 2e-7
    np.testing.assert_allclose(matrix, matrix.T, atol=1e-9 * np.abs(matrix).max())
    np.testing.assert_allclose(numeric, matrix, atol=1e-5 * np.abs(matrix).max())


@pytest.mark.parametrize('bend', [(0.0, 0.0), (-5.0, 10.0)])
def test_in_its_plane_it_is_the_planar_model(bend):
    # The prototype layout is mirror-symmetric about the y-z plane: nothing leaves it, and two
    # implementations (hand-derived and automatic derivatives) meet to rounding.
    design = DiskDesign.from_mapping(BASE, disk_count=12, layout='prototype',
                                     a=[bend[0], 0], b=[bend[1], 0])
    load = [PointLoad(0.2, np.array([0.0, 0.4, -0.3]))]
    planar, spatial = PlanarDiskModel(design), SpatialDiskModel(design)
    two, three = planar.solve(load), spatial.solve(load)
    np.testing.assert_allclose(three.positions, two.positions, atol=1e-9 * L)
    np.testing.assert_allclose(three.tensions, two.tensions,
                               atol=1e-7 * np.abs(two.tensions).max())
    for s in (L, L / 2):
        c2 = planar.compliance(two, [s])[0]
        c3 = spatial.compliance(three, [s])[0]
        # (y, z, theta) of the planar model; its theta turns about -x.
        mapped = c3[np.ix_([1, 2, 3], [1, 2, 3])] * np.array([1, 1, -1])[:, None] * np.array(
            [1, 1, -1])
        np.testing.assert_allclose(mapped, c2, rtol=1e-6, atol=1e-9 * np.abs(c2).max())


@pytest.mark.parametrize('count', [2, 5, 30])
def test_the_planar_model_condenses_the_triangles_out_of_plane_bending_well(count):
    # The triangle's convergent racks bend it out of its plane; the planar model condenses that
    # bending as the continuous arm's, which holds from two disks on.
    design = DiskDesign.from_mapping(BASE, disk_count=count)
    planar, spatial = PlanarDiskModel(design), SpatialDiskModel(design)
    two, three = planar.solve(), spatial.solve()
    for s in (L, L / 2):
        assert planar.stiffness(two, s, [1, 0]) == pytest.approx(
            spatial.stiffness(three, s, Y), rel=0.002)


@pytest.mark.parametrize('a, b', [((0.0, 0.0), (0.0, 0.0)), ((-3.0, 4.0), (0.0, -10.0))])
def test_many_disks_agree_with_the_elastic_tier_in_both_planes(geometry, a, b):
    design = DiskDesign.from_geometry(geometry, length=L, disk_count=30, a=list(a), b=list(b))
    model, state = solved(design)
    x = [L, a[0], a[1], b[0], b[1]]
    for s in (L, L / 2):
        for direction in (X, Y):
            reference = elastic_stiffness(geometry, x, s, direction, 'elastic')
            assert model.stiffness(state, s, direction) == pytest.approx(reference, rel=0.01)


def test_a_large_out_of_plane_load_moves_it_as_the_elastic_tier(geometry):
    design = DiskDesign.from_geometry(geometry, length=L, disk_count=30)
    model = SpatialDiskModel(design)
    load = [PointLoad(L, np.array([1.5, -1.0, 0.0]))]          # a tip deflection ~ L / 60
    state = model.solve(load)
    theirs = solve_statics(geometry, configuration=[L, 0, 0, 0, 0], loads=load,
                           racks_model='elastic').sample([L])[0]
    np.testing.assert_allclose(state.tip_position[:2], theirs[:2],
                               atol=0.01 * np.linalg.norm(theirs[:2]))


@pytest.mark.parametrize('direction', [X, Y])
def test_free_rod_ends_give_the_cantilever_ratio_one_eighth(direction):
    design = DiskDesign.from_mapping(BASE, rod_ends='free')
    model, state = solved(design)
    tip, centre = (model.stiffness(state, s, direction) for s in (L, L / 2))
    assert tip == pytest.approx(3 * design.total_ei / L ** 3, rel=0.01)
    assert tip / centre == pytest.approx(1 / 8, rel=0.01)


def test_parallel_racks_alone_guide_the_tip_in_both_planes():
    design = DiskDesign.from_mapping(BASE, layout=PARALLEL, racks='rigid')
    model, state = solved(design)
    for direction in (X, Y):
        assert model.stiffness(state, L, direction) == pytest.approx(
            12 * design.total_ei / L ** 3, rel=0.01)


def test_twist_is_the_joints_in_series_and_rigid_joints_do_not_twist():
    # Rods a tenth of a millimetre thick: the twist is held by the joints alone (the rods'
    # torsion and bending add ~0.1 % here).
    count, kt = 10, 0.8
    design = DiskDesign.from_mapping(BASE, disk_count=count, rod_diameter=1e-4,
                                     joint_torsion_stiffness=kt)
    model, state = solved(design)
    twist = model.tip_compliance(state)[5, 5]
    assert twist == pytest.approx(count / kt, rel=0.01)
    rigid_model, rigid = solved(DiskDesign.from_mapping(BASE, disk_count=count, rod_diameter=1e-4))
    assert abs(rigid_model.tip_compliance(rigid)[5, 5]) < 1e-9 * count / kt


def test_the_rods_torsion_adds_to_the_joints():
    # Three stiff rods close to the axis: they twist with the backbone, and bend too little
    # (their offset squared) to add anything else.
    count, kt = 10, 0.05
    near = rods_on_a_circle(2e-4, PARALLEL_ANGLES)
    design = DiskDesign.from_mapping(BASE, disk_count=count, rod_diameter=1e-4, layout=near,
                                     joint_torsion_stiffness=kt, rod_modulus=1e13)
    model, state = solved(design)
    gj = design.rod_shear_modulus * math.pi * design.rod_diameter ** 4 / 32
    rods = sum(gj / length for length in model.held_lengths())
    expected = 1 / (kt / count + rods)
    assert model.tip_compliance(state)[5, 5] == pytest.approx(expected, rel=0.02)


@pytest.mark.parametrize('bend, load', [((0.0, 0.0), None), ((-8.0, 5.0), [0.3, -0.2, 0.1])])
def test_the_tip_compliance_is_symmetric_and_positive(bend, load):
    design = DiskDesign.from_mapping(BASE, disk_count=8, a=list(bend),
                                     joint_torsion_stiffness=0.3)
    model = SpatialDiskModel(design)
    state = model.solve([PointLoad(L, np.array(load))] if load else ())
    c = model.tip_compliance(state)
    np.testing.assert_allclose(c, c.T, atol=1e-9 * np.abs(c).max())
    assert np.all(np.linalg.eigvalsh((c + c.T) / 2) > 1e-12 * np.abs(c).max())


def test_clearance_lets_the_middle_yield_in_3d():
    stiffness = {}
    for clearance in (0.0, 0.5e-3):
        model = SpatialDiskModel(DiskDesign.from_mapping(BASE, disk_count=15,
                                                         hole_clearance=clearance))
        rest = model.solve()
        force = np.array([0.03, 0.04, 0.0])
        for s in (L, L / 2):
            loaded = model.solve([PointLoad(s, force)], initial=rest)
            station = int(np.argmin(np.abs(loaded.s - s)))
            moved = (loaded.positions[station] - rest.positions[station]) @ force
            stiffness[clearance, s] = force @ force / moved
            assert np.max(np.linalg.norm(loaded.hole_offsets, axis=2)) <= (
                clearance / 2 * 1.001 + 1e-12)
    assert stiffness[0.5e-3, L / 2] < 0.8 * stiffness[0.0, L / 2]
    assert stiffness[0.5e-3, L] > 0.5 * stiffness[0.0, L]


@pytest.mark.parametrize('count', [1, 2, 3, 100])
def test_every_disk_count_solves_in_3d(count):
    model, state = solved(DiskDesign.from_mapping(BASE, disk_count=count, a=[-4, 3]))
    for direction in (X, Y):
        assert 0 < model.stiffness(state, L, direction) < math.inf
    assert np.all(model.bay_buckling(state) > 0)


def test_the_strongest_bend_solves_and_a_folding_load_is_refused():
    # rho |u| = 0.36, the default arm's strongest allowed bend: 1.4 turns of a circle, bent
    # about a diagonal; the joints' swings add up to |u| L.
    model, state = solved(DiskDesign.from_mapping(BASE, a=[-21.2, 21.2]))
    swing = np.linalg.norm(state.joint_rotations[:, :2], axis=1)
    assert np.sum(swing) == pytest.approx(math.hypot(21.2, 21.2) * L, rel=0.01)
    assert 0 < model.stiffness(state, L, X) < math.inf
    with pytest.raises(StaticsError, match='applied only up to'):
        SpatialDiskModel(DiskDesign.from_mapping(BASE, disk_count=5)).solve(
            [PointLoad(L / 2, np.array([400.0, 300.0, 0.0]))], max_iterations=30)


def test_what_needs_3d_is_said_and_bad_inputs_are_refused():
    assert needs_3d(DiskDesign.from_mapping(BASE)) is None
    assert 'twist' in needs_3d(DiskDesign.from_mapping(BASE, joint_torsion_stiffness=1.0))
    assert 'out of the y-z plane' in needs_3d(DiskDesign.from_mapping(BASE, b=[0, 1.0]))
    assert 'out-of-plane force' in needs_3d(DiskDesign.from_mapping(BASE),
                                            [PointLoad(L, np.array([1.0, 0, 0]))])
    assert 'asked for' in needs_3d(DiskDesign.from_mapping(BASE, statics='3d'))
    # The triangle's convergent racks turn about the axis: its whole motion needs 3D, the
    # prototype's mirror-symmetric layout stays in its plane.
    assert 'not mirror-symmetric' in needs_3d(DiskDesign.from_mapping(BASE), whole_motion=True)
    assert needs_3d(DiskDesign.from_mapping(BASE, layout='prototype'), whole_motion=True) is None
    # One disk: the planar model's continuous out-of-plane condensation is not the one joint's.
    assert 'one disk' in needs_3d(DiskDesign.from_mapping(BASE, disk_count=1))
    assert needs_3d(DiskDesign.from_mapping(BASE, disk_count=1, layout='prototype')) is None
    model, state = solved(DiskDesign.from_mapping(BASE, disk_count=3))
    with pytest.raises(KinematicsError, match='compliance points'):
        model.compliance(state, [-0.1])
    with pytest.raises(KinematicsError, match='non-zero 3-vector'):
        model.stiffness(state, L, [0, 0, 0])
    with pytest.raises(KinematicsError, match='outside the arm'):
        model.solve([{'s': 0.5, 'force': [0, 1, 0]}])
