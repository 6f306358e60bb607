#!/usr/bin/env python3
"""The disk-resolved statics: its cost against the elastic tier, and a design sweep on Dask.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/disk_benchmark.py [--quick]``.
Writes ``results/disk.md`` and ``results/disk.csv`` beside this script and (full runs only)
the table into ``dsbeam_control/doc/stiffness.md`` between the disk-benchmark markers.

Measured side by side in one run, medians of repeated calls:

- one planar disk-resolved solve of the default arm straight (N = 30 disks, ideal holes) and
  its tangent tip stiffness, against the elastic tier's tip stiffness (two statics solves);
- the same with hole clearance (nonlinear: the secant stiffness under 0.1 N, the clearance
  continuation) at N = 30;
- the 3D model at N = 30: solve and 6x6 tip compliance with ideal holes; nonlinear with
  clearance 0.1 mm, the rest solve and a 0.1 N load out of every symmetry plane from it;
- the simulator's scene physics per evaluation (dsbeam_sim_node's ArmModel, the racks moving
  a little between evaluations as they do at the state rate): statics_elastic, disks in a
  planar scene, with clearance in a planar scene, in a 3D scene (the triangle layout's motion
  out of the plane needs the 3D model) and with twisting joints, all warm;
- a sweep of 1,000 linear designs (the prototype layout over disk count, rod diameter and rod
  offset) on the local Dask cluster with 2 workers and with 1 worker, its speed-up, and that
  both runs wrote the same results.
"""

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time

import numpy as np
from dsbeam_control.benchmarking import update_readme_section, write_results
from dsbeam_control.design_study import load_study, run_sweep
from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
from dsbeam_control.kinematics.disk_design import DiskDesign
from dsbeam_control.kinematics.disk_spatial import SpatialDiskModel
from dsbeam_control.kinematics.disk_statics import PlanarDiskModel
from dsbeam_control.kinematics.statics import stiffness as elastic_stiffness

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
SWEEP = """
base: {{layout: prototype, length: 0.3, body_length: 0.3}}
sweep:
  disk_count: {{from: 5, to: 40, count: {n}}}
  rod_diameter: {{from: 5.0e-4, to: 2.0e-3, count: {n}, scale: log}}
  rod_offset: {{from: 4.0e-3, to: 2.0e-2, count: {n}}}
"""


def median_ms(call, repeats):
    """Median wall time of ``call`` over ``repeats`` calls after one warm call [ms]."""
    call()                                   # warm: imports, caches
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def solve_costs(repeats):
    """Rows of the solve costs: disks linear, the elastic tier, disks with clearance."""
    geometry = ArmGeometry.default()
    length = 0.3
    ideal = DiskDesign.from_geometry(geometry, length=length, disk_count=30)
    loose = DiskDesign.from_geometry(geometry, length=length, disk_count=30,
                                     hole_clearance=1e-4)

    def disks_linear():
        model = PlanarDiskModel(ideal)
        state = model.solve()
        return model.stiffness(state, length, [1.0, 0.0])

    def disks_clearance():
        model = PlanarDiskModel(loose)
        rest = model.solve()
        return model.solve([{'s': length, 'force': [0.0, 0.1, 0.0]}], initial=rest)

    def elastic():
        return elastic_stiffness(geometry, [length, 0, 0, 0, 0], length, [0, 1, 0], 'elastic')
    def spatial_linear():
        model = SpatialDiskModel(ideal)
        state = model.solve()
        return 1.0 / model.tip_compliance(state)[1, 1]

    def spatial_clearance():
        model = SpatialDiskModel(loose)
        rest = model.solve()
        return model.solve([{'s': length, 'force': [0.06, 0.08, 0.0]}], initial=rest)
    few = max(1, repeats // 10)
    rows = [
        {'case': 'planar disks N=30, ideal holes: solve + tangent tip stiffness',
         'ms': median_ms(disks_linear, repeats), 'value': disks_linear()},
        {'case': 'elastic tier: tip stiffness (two statics solves)',
         'ms': median_ms(elastic, repeats), 'value': elastic()},
        {'case': 'planar disks N=30, clearance 0.1 mm: rest + 0.1 N loaded solve',
         'ms': median_ms(disks_clearance, few), 'value': float('nan')},
        {'case': '3D disks N=30, ideal holes: solve + 6x6 tip compliance',
         'ms': median_ms(spatial_linear, few), 'value': spatial_linear()},
        {'case': '3D disks N=30, clearance 0.1 mm: rest + (0.06, 0.08, 0) N loaded solve '
                 '(nonlinear)', 'ms': median_ms(spatial_clearance, few),
         'value': float('nan')},
    ]
    return rows


SCENES = [
    ('statics_elastic', 'racks: elastic\nphysics: statics_elastic'),
    ('disks, planar scene', 'planar: true\nracks: elastic\ndisks: {}'),
    ('disks with clearance 0.2 mm, planar scene',
     'planar: true\nracks: elastic\ndisks: {hole_clearance: 2.0e-4}'),
    ('disks, 3D scene (the triangle moves out of its plane too)', 'racks: elastic\ndisks: {}'),
    ('disks with twisting joints, 3D', 'racks: elastic\ndisks: {joint_torsion_stiffness: 0.5}'),
]


def scene_costs(evaluations):
    """Rows of the simulator's scene physics per evaluation, the racks moving between them."""
    from dsbeam_sim_node.arm_model import ArmModel
    from dsbeam_sim_node.scene import parse_scene
    geometry = ArmGeometry.default()
    racks = [rack_lengths_exact(geometry, [0.2 + 1e-4 * k, 0.05 * k, 0.0, 0.0, 0.0])
             for k in range(evaluations + 1)]
    rows = []
    for name, text in SCENES:
        model = ArmModel(geometry, parse_scene('loads: [{s: 0.1, force: [0.0, 0.5, 0.0]}]\n'
                                               + text))
        model.evaluate(racks[0])                 # the scene's first (cold) solve
        times = []
        for q in racks[1:]:
            start = time.perf_counter()
            snapshot = model.evaluate(q)
            times.append(time.perf_counter() - start)
            assert snapshot.valid and snapshot.tier == model.physics, snapshot.message
        rows.append({'case': 'scene physics %s: one evaluation (warm)' % name,
                     'ms': 1e3 * statistics.median(times), 'value': float('nan')})
    return rows


def sweep_costs(per_axis):
    """Rows of the sweep on 2 workers and on 1; design count, solved count, same files."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'sweep.yaml')
        with open(path, 'w') as stream:
            stream.write(SWEEP.format(n=per_axis))
        designs, probe, _ = load_study(path)
        rows, outputs = [], []
        for workers in (2, 1):
            out = os.path.join(tmp, 'out%d.jsonl' % workers)
            start = time.perf_counter()
            run_sweep(designs, probe, out, workers=workers)
            seconds = time.perf_counter() - start
            with open(out) as stream:
                outputs.append(stream.read())
            rows.append({'case': '%d-design sweep, local Dask cluster, %d worker%s'
                         % (len(designs), workers, 's' if workers > 1 else ''),
                         'ms': 1e3 * seconds, 'value': float(workers)})
        solved = sum('"ratio"' in line for line in outputs[0].splitlines())
        same = outputs[0] == outputs[1]
    return rows, len(designs), solved, same


def main(argv=None):
    """Run the benchmark; write the results (and the docs' table on a full run)."""
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='fewer repeats and a 125-design sweep; the docs are not updated')
    args = parser.parse_args(argv)
    repeats = 5 if args.quick else 30
    print('disk benchmark: solve costs (%d repeats each)...' % repeats, file=sys.stderr)
    rows = solve_costs(repeats)
    print('disk benchmark: the scene physics...', file=sys.stderr)
    rows += scene_costs(5 if args.quick else 20)
    print('disk benchmark: the sweep on 2 workers and on 1...', file=sys.stderr)
    sweep_rows, count, solved, same = sweep_costs(5 if args.quick else 10)
    rows += sweep_rows
    two, one = sweep_rows[0]['ms'], sweep_rows[1]['ms']
    lines = ['Machine: %s, %s, %d CPUs; Python %s; numpy %s. %s run.' % (
        platform.machine(), platform.processor() or 'cpu', os.cpu_count() or 0,
        platform.python_version(), np.__version__, 'Quick' if args.quick else 'Full'), '',
        '| case | median time | figure |', '| --- | ---: | ---: |']
    for row in rows:
        figure = '' if not np.isfinite(row['value']) or 'worker' in row['case'] else (
            '%.4g N/m' % row['value'])
        shown = '%.1f ms' % row['ms'] if row['ms'] < 1e4 else '%.1f s' % (row['ms'] / 1e3)
        lines.append('| %s | %s | %s |' % (row['case'], shown, figure))
    by_case = {row['case']: row['ms'] for row in rows}
    elastic_scene = by_case['scene physics statics_elastic: one evaluation (warm)']
    lines += ['', 'Planar disks against the elastic tier: %.1f times its time per tip '
              'stiffness (%.1f ms, target <= 20 ms).' % (rows[0]['ms'] / rows[1]['ms'],
                                                         rows[0]['ms']),
              '3D disks: %.1f times the planar solve with ideal holes; with clearance, one '
              'nonlinear 3D solve (rest and loaded) %.0f ms.' % (rows[3]['ms'] / rows[0]['ms'],
                                                                 rows[4]['ms']),
              'Scene physics per evaluation against statics_elastic (%.1f ms): %s.' % (
                  elastic_scene, ', '.join('%s %.1f times' % (name, by_case[
                      'scene physics %s: one evaluation (warm)' % name] / elastic_scene)
                      for name, _ in SCENES[1:])),
              'Sweep: %d designs (%d solved) in %.1f s on 2 workers (target <= 60 s), %.1f s '
              'on 1: speed-up %.2f; both runs wrote %s.' % (
                  count, solved, two / 1e3, one / 1e3, one / two,
                  'the same file' if same else 'DIFFERENT files'), '']
    text = '\n'.join(lines)
    print(text)
    write_results(RESULTS, 'disk', text, rows)
    if not args.quick:
        page = update_readme_section('disk-benchmark', text)
        print('disk benchmark: the table is in %s' % page, file=sys.stderr)
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
