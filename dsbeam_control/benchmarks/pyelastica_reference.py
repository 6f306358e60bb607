#!/usr/bin/env python3
"""The disk-resolved statics held against PyElastica (Cosserat rods, written by others).

Run: ``ros2_ws/run python dsbeam_control/benchmarks/pyelastica_reference.py [--quick]``.
Writes ``results/pyelastica_reference.md`` and ``.csv`` beside this script and (full runs only)
the table into ``dsbeam_control/doc/stiffness.md`` between the pyelastica markers.

PyElastica has no static solver and no rod sliding through a hole, so the designs are those
whose mechanics both model without either: three designs of the default arm's rods (six NiTi
cores of 1 mm, L = 0.3 m, 30 disks) in the three regimes the rack ends set, each loaded far
into large deflection (the secant stiffness, not the linear one) and run to rest with damping:

1. rod ends free: the rods bend together, the disk model against one Cosserat rod of the six
   rods' EI, clamped at the guide, pushed at the tip;
2. the three parallel racks held rigid (no convergent racks): the tip keeps its angle, against
   the Cosserat rod clamped at the guide with its tip's directors held, pushed at the tip;
3. all six racks held rigid: the tip is clamped, against the Cosserat rod clamped at both ends,
   pushed at the centre.

E is scaled down by 1e3 in PyElastica (its explicit time step goes with sqrt(rho / E)); the
force is scaled with it, so the deflection is the same. Target: within 5 %.
"""

import argparse
import math
import os
import sys
import time

import numpy as np
from dsbeam_control.benchmarking import update_readme_section, write_results
from dsbeam_control.kinematics.disk_design import DiskDesign
from dsbeam_control.kinematics.disk_statics import PlanarDiskModel
from dsbeam_control.kinematics.loads import PointLoad

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
L = 0.3
RHO = 0.012
PHI = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
PARALLEL = [{'proximal': [RHO * math.cos(p), RHO * math.sin(p)],
             'distal': [RHO * math.cos(p), RHO * math.sin(p)]} for p in PHI]
E_SCALE = 1e-3
# (name, design overrides, where the load is, the tip's constraint in PyElastica, the load
# as a fraction of the linear stiffness times L: large deflection)
CASES = [
    ('rod ends free, tip load', {'rod_ends': 'free'}, L, 'free', 0.25),
    ('parallel racks rigid, tip load', {'layout': PARALLEL, 'racks': 'rigid'}, L, 'guided',
     0.25),
    ('all racks rigid, centre load', {'racks': 'rigid'}, L / 2, 'clamped', 0.05),
]


def disk_secant(design, s, force):
    """The disk model's in-plane secant stiffness at s under ``force`` [N] (and the move)."""
    model = PlanarDiskModel(design)
    rest = model.solve()
    loaded = model.solve([PointLoad(s, np.array([0.0, force, 0.0]))], initial=rest)
    moved = (np.interp(s, loaded.s, loaded.positions[:, 1])
             - np.interp(s, rest.s, rest.positions[:, 1]))
    return force / moved, moved


def elastica_secant(ei, s, force, tip, elements, settle):
    """PyElastica's secant stiffness of one rod of bending stiffness ``ei`` (E scaled).

    Run for ``settle`` radians of its first bending mode (critically damped), the load ramped
    up over the first quarter.
    """
    from elastica.boundary_conditions import GeneralConstraint, OneEndFixedBC
    from elastica.dissipation import AnalyticalLinearDamper
    from elastica.external_forces import NoForces
    from elastica.modules import BaseSystemCollection, Constraints, Damping, Forcing
    from elastica.rod.cosserat_rod import CosseratRod
    from elastica.timestepper import integrate
    from elastica.timestepper.symplectic_steppers import PositionVerlet

    class System(BaseSystemCollection, Constraints, Forcing, Damping):
        pass

    class PointForce(NoForces):
        """A force on one node, ramped up over the first ``ramp`` seconds."""

        def __init__(self, node, force, ramp):
            super().__init__()
            self.node, self.force, self.ramp = node, force, ramp

        def apply_forces(self, system, time=0.0):
            system.external_forces[:, self.node] += self.force * min(1.0, time / self.ramp)

    modulus = 7.5e10 * E_SCALE
    # A soft shear modulus: shear adds 3 E r^2 / (4 G L^2) (5e-4 here) to the deflection and
    # lets the explicit step be ten times longer (the shear-rotation mode limits it).
    shear = modulus / 100
    radius = (4 * ei * E_SCALE / (math.pi * modulus)) ** 0.25      # the same I at scaled E
    density = 1000.0
    system = System()
    rod = CosseratRod.straight_rod(elements, np.zeros(3), np.array([0.0, 0.0, 1.0]),
                                   np.array([1.0, 0.0, 0.0]), L, radius, density,
                                   youngs_modulus=modulus, shear_modulus=shear)
    system.append(rod)
    system.constrain(rod).using(OneEndFixedBC, constrained_position_idx=(0,),
                                constrained_director_idx=(0,))
    if tip == 'guided':
        system.constrain(rod).using(GeneralConstraint, constrained_position_idx=(-1,),
                                    constrained_director_idx=(-1,),
                                    translational_constraint_selector=np.array([False] * 3),
                                    rotational_constraint_selector=np.array([True] * 3))
    elif tip == 'clamped':
        # Held in angle and across, free along the axis: the arm slides in the guide.
        system.constrain(rod).using(GeneralConstraint, constrained_position_idx=(-1,),
                                    constrained_director_idx=(-1,),
                                    translational_constraint_selector=np.array(
                                        [True, True, False]),
                                    rotational_constraint_selector=np.array([True] * 3))
    mass_per_length = density * math.pi * radius ** 2
    first_mode = 3.516 * math.sqrt(ei * E_SCALE / (mass_per_length * L ** 4))
    final_time = settle / first_mode
    node = int(round(s / L * elements))
    system.add_forcing_to(rod).using(PointForce, node, np.array([0.0, force * E_SCALE, 0.0]),
                                     0.25 * final_time)
    dl = L / elements
    dt = 0.3 * min(dl * math.sqrt(density / modulus), 0.5 * radius * math.sqrt(density / shear))
    # Uniform damping (translation and rotation alike): the older per-mass form damps the
    # rotation of so thin a rod so hard that it barely bends.
    system.dampen(rod).using(AnalyticalLinearDamper, uniform_damping_constant=2.0 * first_mode,
                             time_step=dt)
    system.finalize()
    steps = int(final_time / dt)
    integrate(PositionVerlet(), system, final_time, steps, progress_bar=False)
    y = rod.position_collection[1]
    if not np.all(np.isfinite(rod.position_collection)):
        raise RuntimeError('PyElastica went non-finite (dt %g)' % dt)
    moved = float(np.interp(s, np.linspace(0, L, elements + 1), y))
    return force / moved, moved, steps


def main(argv=None):
    """Run the cases; write the results (and the docs' table on a full run)."""
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='a coarse rod and a short run; the docs are not updated')
    args = parser.parse_args(argv)
    elements, settle = (20, 12.0) if args.quick else (40, 16.0)
    rows = []
    for name, overrides, s, tip, load in CASES:
        design = DiskDesign.from_mapping({'length': L, 'body_length': 0.4, 'disk_count': 30,
                                          **overrides})
        linear = PlanarDiskModel(design)
        rest = linear.solve()
        k_linear = linear.stiffness(rest, s, [1.0, 0.0])
        force = load * k_linear * L
        ours, moved = disk_secant(design, s, force)
        start = time.perf_counter()
        coarse, _, steps = elastica_secant(design.total_ei, s, force, tip, elements, settle)
        fine, _, more = elastica_secant(design.total_ei, s, force, tip, 2 * elements, settle)
        # PyElastica's clamps act on the end elements' directors, half an element in: its
        # error is first order in the element length, removed by extrapolating n and 2n.
        theirs = 2 * fine - coarse
        seconds = time.perf_counter() - start
        rows.append({'case': name, 'force_N': force, 'deflection_m': moved,
                     'disks_N_per_m': ours, 'pyelastica_N_per_m': theirs,
                     'pyelastica_n_N_per_m': coarse, 'pyelastica_2n_N_per_m': fine,
                     'difference': ours / theirs - 1, 'linear_N_per_m': k_linear,
                     'pyelastica_steps': steps + more, 'pyelastica_s': seconds})
        print('%s: disks %.4g N/m, PyElastica %.4g N/m (%+.2f %%), %d steps in %.0f s'
              % (name, ours, theirs, 100 * (ours / theirs - 1), steps + more, seconds),
              file=sys.stderr)
    lines = ['%s run: PyElastica rods of %d and %d elements extrapolated, each run %g radians '
             'of its first mode to rest (E x %g).' % ('Quick' if args.quick else 'Full',
                                                     elements, 2 * elements, settle, E_SCALE),
             '', '| case | load | deflection | linear | disks, secant | PyElastica n, 2n | '
             'PyElastica, extrapolated | difference |',
             '| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |']
    for r in rows:
        lines.append('| %s | %.3g N | %.3g mm | %.4g N/m | %.4g N/m | %.4g, %.4g N/m | %.4g N/m '
                     '| %+.2f %% |' % (
                         r['case'], r['force_N'], 1e3 * r['deflection_m'], r['linear_N_per_m'],
                         r['disks_N_per_m'], r['pyelastica_n_N_per_m'],
                         r['pyelastica_2n_N_per_m'], r['pyelastica_N_per_m'],
                         100 * r['difference']))
    worst = max(abs(r['difference']) for r in rows)
    lines += ['', 'Largest difference %.2f %% (target 5 %%).' % (100 * worst), '']
    text = '\n'.join(lines)
    print(text)
    write_results(RESULTS, 'pyelastica_reference', text, rows)
    if not args.quick:
        update_readme_section('pyelastica', text)
    return 0 if worst <= 0.05 else 1


if __name__ == '__main__':
    sys.exit(main())
