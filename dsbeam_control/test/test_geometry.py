"""ArmGeometry: embedded default, overrides, range checks with specific errors."""

import dataclasses
import math

import numpy as np
import pytest
from dsbeam_control.kinematics import ArmGeometry, GeometryError


def test_default_matches_model_md(geometry):
    assert geometry.rack_circumradius == 0.012
    assert geometry.body_length == 0.40
    assert (geometry.length_min, geometry.length_max) == (0.05, 0.35)
    assert geometry.encoder_counts == 4096
    assert math.isclose(geometry.ei, 6 * 75e9 * math.pi * 1e-12 / 64)
    assert 0.0215 < geometry.ei < 0.0225
    assert math.isclose(geometry.encoder_step, 2 * math.pi * 0.005 / 4096)
    # Rack layout: parallel rack 0 on +y; the triangle side is rho * sqrt(3).
    np.testing.assert_allclose(geometry.parallel_offsets[0], [0, 0.012], atol=1e-15)
    side = np.linalg.norm(geometry.parallel_offsets[0] - geometry.parallel_offsets[1])
    assert math.isclose(side, 0.012 * math.sqrt(3))
    np.testing.assert_allclose(np.linalg.norm(geometry.convergent_slopes, axis=1),
                               side / 0.40)


def test_geometry_is_immutable(geometry):
    with pytest.raises(dataclasses.FrozenInstanceError):
        geometry.body_length = 1.0
    with pytest.raises(ValueError):
        geometry.parallel_offsets[0, 0] = 1.0


def test_keyword_and_file_overrides(tmp_path):
    g = ArmGeometry.load(length_max=0.3, bending_stiffness=0.05)
    assert g.length_max == 0.3 and g.ei == 0.05
    path = tmp_path / 'arm.yaml'
    path.write_text('rack_circumradius: 0.01\nbody_length: 0.5\n')
    g = ArmGeometry.load(str(path), disk_pitch=0.02)
    assert (g.rack_circumradius, g.body_length, g.disk_pitch) == (0.01, 0.5, 0.02)
    assert g.length_max == 0.35  # untouched default


@pytest.mark.parametrize('name,value', [
    ('rack_circumradius', 0.0), ('rack_circumradius', -0.01), ('body_length', 100.0),
    ('bend_limit', 1.0), ('bend_limit', 0.0), ('encoder_counts', 0), ('disk_pitch', float('nan')),
    ('rack_max_velocity', float('inf')), ('rack_youngs_modulus', -1.0), ('pinion_radius', 1.0),
])
def test_out_of_range_parameter_is_named_with_value_and_range(name, value):
    with pytest.raises(GeometryError) as err:
        ArmGeometry.load(**{name: value})
    text = str(err.value)
    assert name in text and 'allowed range' in text and repr(value) in text


def test_inconsistent_lengths_and_wrong_types():
    with pytest.raises(GeometryError, match='length_min < length_max'):
        ArmGeometry.load(length_min=0.3, length_max=0.2)
    with pytest.raises(GeometryError, match='length_max <= body_length'):
        ArmGeometry.load(length_max=0.45)
    with pytest.raises(GeometryError, match='must be a number'):
        ArmGeometry.load(body_length='0.4')
    with pytest.raises(GeometryError, match='must be a number'):
        ArmGeometry.load(body_length=True)
    with pytest.raises(GeometryError, match='must be an integer'):
        ArmGeometry.load(encoder_counts=4096.5)
    with pytest.raises(GeometryError, match='unknown geometry parameter.*rho'):
        ArmGeometry.load(rho=0.01)


def test_bad_files(tmp_path):
    with pytest.raises(GeometryError, match='cannot read geometry file'):
        ArmGeometry.load(str(tmp_path / 'missing.yaml'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('- 1\n- 2\n')
    with pytest.raises(GeometryError, match='must hold a mapping'):
        ArmGeometry.load(str(bad))
    broken = tmp_path / 'broken.yaml'
    broken.write_text('body_length: [\n')
    with pytest.raises(GeometryError, match='cannot read geometry file'):
        ArmGeometry.load(str(broken))


def test_rack_paths_are_as_long_as_the_racks():
    """Each sampled rack path is a curve whose length is that rack's exact length."""
    from dsbeam_control.kinematics import make_tier, rack_lengths_exact
    g = ArmGeometry.default()
    tier = make_tier('exact_3d')
    for x in ([0.2, 0.0, 0.0, 0.0, 0.0], [0.25, 1.0, 6.0, -3.0, 2.0], [0.05, 0.0, 9.0, 0.0, 0.0]):
        s = np.linspace(0.0, x[0], 2001)
        points, frames = tier.backbone(g, np.array(x), s)
        paths = g.rack_paths(x[0], points, frames)
        assert paths.shape == (6, len(s), 3)
        lengths = np.sum(np.linalg.norm(np.diff(paths, axis=1), axis=2), axis=1)
        # Chords of a smooth curve fall short by O(h^2): 1e-7 m at 2000 segments here.
        np.testing.assert_allclose(lengths, rack_lengths_exact(g, x), atol=1e-7)
        np.testing.assert_allclose(paths[:, 0, :2], g.rack_offsets_at_guide(x[0]), atol=1e-15)
