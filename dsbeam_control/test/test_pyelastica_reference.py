"""The disk-resolved statics against PyElastica's Cosserat rods (others' code, pinned for this).

The benchmark ``benchmarks/pyelastica_reference.py`` runs three designs with fine rods; here two
of them run with coarse rods (10 and 20 elements, extrapolated: the clamps' error is first
order in the element length), so that every CI run holds the model against an implementation
nobody here wrote. Large deflection (the secant stiffness), the issue's 5 %.
"""

import pytest
from dsbeam_control.kinematics.disk_design import DiskDesign
from dsbeam_control.kinematics.disk_statics import PlanarDiskModel
from script_helpers import load_script


def reference():
    return load_script('pyelastica_reference')


@pytest.mark.parametrize('case', ['rod ends free, tip load', 'all racks rigid, centre load'])
def test_the_disk_model_bends_as_pyelastica(case):
    ref = reference()
    _, overrides, s, tip, load = next(c for c in ref.CASES if c[0] == case)
    design = DiskDesign.from_mapping({'length': ref.L, 'body_length': 0.4, 'disk_count': 30,
                                      **overrides})
    linear = PlanarDiskModel(design)
    force = load * linear.stiffness(linear.solve(), s, [1.0, 0.0]) * ref.L
    ours, moved = ref.disk_secant(design, s, force)
    assert moved > 0.04 * ref.L if s == ref.L else moved > 0.04 * ref.L / 2   # large deflection
    coarse = ref.elastica_secant(design.total_ei, s, force, tip, 10, 8.0)[0]
    fine = ref.elastica_secant(design.total_ei, s, force, tip, 20, 8.0)[0]
    assert ours == pytest.approx(2 * fine - coarse, rel=0.05)
