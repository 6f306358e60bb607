#!/usr/bin/env python3
"""Statics from a cold start: every solvable case converges, every other one is refused.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/statics_cold_benchmark.py [--quick]``.
Writes ``results/statics_cold.md`` and ``results/statics_cold.csv`` beside this script and
(full runs only) the table into ``dsbeam_sim_node/doc/simulator.md`` between the statics-cold
markers.

A seeded set of cases over the workspace: held racks of configurations spread uniformly inside
the arm's limits, loaded by one or two point loads, by a distributed load (with or without a
point load), or pressed by an obstacle (a sphere or a post) pushed into the unloaded arm; load
magnitudes log-uniform up to well past where the statics refuses. Each case is solved cold
(``solve_statics`` without ``initial``) with rigid and with elastic racks. A case the cold
solve refuses is then tried by continuation: the load (or the obstacle's push) ramped up in
twenty warm-started steps. If the ramp reaches the full load, the case was solvable and the
cold solve failed it; if the ramp is refused too, the case is unsolvable and the cold refusal
stands (its reason is reported). Times are of the cold solves.
"""

import argparse
import os
import platform
import re
import sys
import time

import numpy as np
from dsbeam_control.benchmarking import update_readme_section, write_results
from dsbeam_control.kinematics import ArmGeometry, make_tier, rack_lengths_exact
from dsbeam_control.kinematics.configuration import uniform_configurations
from dsbeam_control.kinematics.contact import PointContact
from dsbeam_control.kinematics.loads import PointLoad, StaticsError
from dsbeam_control.kinematics.obstacles import Cylinder, Sphere
from dsbeam_control.kinematics.statics import solve_statics

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
RAMP_STEPS = 20
CONTACT_GAIN, ARM_RADIUS = 100.0, 0.015        # as the scenes (dsbeam_sim_node/scenes)
MAX_POINT_LOAD, MAX_DISTRIBUTED, MAX_PUSH = 30.0, 300.0, 0.03   # [N], [N/m], [m]


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def make_cases(geometry, rng, count):
    """Seeded cases: dicts with the held configuration, a kind, and what loads it."""
    xs = uniform_configurations(geometry, rng, count)
    kinds = ('point', 'two points', 'distributed', 'distributed and point', 'sphere', 'post')
    cases = []
    for i, x in enumerate(xs):
        kind = kinds[i % len(kinds)]
        length = x[0]
        case = {'x': x, 'kind': kind, 'loads': [], 'distributed': np.zeros(3), 'push': None}

        def force():
            return _unit(rng) * MAX_POINT_LOAD * 10 ** rng.uniform(-3, 0)
        if kind in ('point', 'two points', 'distributed and point'):
            case['loads'].append(PointLoad(rng.uniform(0.3, 1.0) * length, force()))
        if kind == 'two points':
            case['loads'].append(PointLoad(rng.uniform(0.3, 1.0) * length, force()))
        if kind.startswith('distributed'):
            case['distributed'] = _unit(rng) * MAX_DISTRIBUTED * 10 ** rng.uniform(-3, 0)
        if kind in ('sphere', 'post'):
            s = rng.uniform(0.3, 0.9) * length
            positions, rotations = make_tier('exact_3d').backbone(geometry, x, np.array([s]))
            tangent = rotations[0][:, 2]
            normal = _unit(rng)
            normal -= (normal @ tangent) * tangent
            normal /= np.linalg.norm(normal)
            radius = rng.uniform(0.005, 0.03)
            case['push'] = {'kind': kind, 'point': positions[0], 'normal': normal,
                            'axis': np.cross(normal, tangent), 'radius': radius,
                            'depth': MAX_PUSH * 10 ** rng.uniform(-2.5, 0)}
        cases.append(case)
    return cases


def _obstacle(push, fraction):
    """The case's obstacle with ``fraction`` of its push into the arm."""
    centre = push['point'] + push['normal'] * (ARM_RADIUS + push['radius']
                                               - fraction * push['depth'])
    if push['kind'] == 'sphere':
        return Sphere(centre, push['radius'])
    return Cylinder(centre, push['axis'], push['radius'])


def solve_case(geometry, case, model, fraction=1.0, initial=None):
    """solve_statics of ``case`` at ``fraction`` of its load (or push)."""
    contact = None
    if case['push'] is not None:
        contact = PointContact([_obstacle(case['push'], fraction)], CONTACT_GAIN, ARM_RADIUS)
    loads = [PointLoad(ld.s, ld.force * fraction) for ld in case['loads']]
    return solve_statics(geometry, racks=case['q'], unloaded=case['x'], loads=loads,
                         distributed=case['distributed'] * fraction, racks_model=model,
                         contact=contact, initial=initial)


def ramp(geometry, case, model):
    """Continuation to the full load: (reached, the fraction refused at, its reason)."""
    result = None
    for k in range(1, RAMP_STEPS + 1):
        fraction = k / RAMP_STEPS
        try:
            result = solve_case(geometry, case, model, fraction, result)
        except StaticsError as exc:
            return False, fraction, str(exc)
    return True, 1.0, ''


def run(geometry, cases, models):
    """Solve every case cold with each model; classify the refusals by continuation."""
    rows = []
    for model in models:
        for i, case in enumerate(cases):
            start = time.perf_counter()
            try:
                result = solve_case(geometry, case, model)
                outcome, reason, iterations = 'converged', '', result.iterations
            except StaticsError as exc:
                outcome, reason, iterations = 'refused', str(exc), 0
            elapsed = time.perf_counter() - start
            row = {'model': model, 'case': i, 'kind': case['kind'], 'outcome': outcome,
                   'time_s': elapsed, 'iterations': iterations, 'reason': reason,
                   'ramp_reached': '', 'ramp_refused_at': ''}
            if outcome == 'refused':
                reached, at, _ = ramp(geometry, case, model)
                row['ramp_reached'], row['ramp_refused_at'] = reached, '' if reached else at
                if reached:
                    row['outcome'] = 'FAILED (solvable)'
            rows.append(row)
            print('%s %3d %-22s %-18s %7.1f ms %s' % (model, i, case['kind'], row['outcome'],
                                                      elapsed * 1e3, reason[:60]),
                  file=sys.stderr)
    return rows


def summarize(rows, models, count, header):
    """The Markdown text: outcomes and times per model, the refusal reasons."""
    lines = [header, '',
             '| racks | cases | converged cold | refused, unsolvable (the ramp refused too) '
             '| solvable but not converged cold | median time [ms] | p99 time [ms] '
             '| median time, converged [ms] | max iterations |',
             '|---|---|---|---|---|---|---|---|---|']
    for model in models:
        mine = [r for r in rows if r['model'] == model]
        times = np.array([r['time_s'] for r in mine]) * 1e3
        ok = [r for r in mine if r['outcome'] == 'converged']
        lines.append('| %s | %d | %d | %d | **%d** | %.3g | %.3g | %.3g | %d |' % (
            model, len(mine), len(ok), sum(r['outcome'] == 'refused' for r in mine),
            sum(r['outcome'].startswith('FAILED') for r in mine), np.median(times),
            np.percentile(times, 99), np.median([r['time_s'] for r in ok]) * 1e3,
            max(r['iterations'] for r in mine)))
    reasons = {}
    for r in rows:
        if r['reason']:
            # The message up to its figures: "the load bends the arm past its limit", ...
            key = (r['model'], r['outcome'],
                   re.sub(r'\d+', 'N', r['reason'].split(':')[0].split(' (')[0]))
            reasons.setdefault(key, []).append(r['ramp_refused_at'])
    lines += ['', 'Refusals of the cold solves, by reason (the start of the message; every '
              'refusal carries one), and where the ramp was refused in turn:', '',
              '| racks | outcome | reason | cases | ramp refused at (fraction of the load) |',
              '|---|---|---|---|---|']
    for (model, outcome, reason), at in sorted(reasons.items()):
        fractions = sorted(float(f) for f in at if f != '')
        lines.append('| %s | %s | %s | %d | %s |' % (
            model, outcome, reason, len(at), '%.2f to %.2f' % (fractions[0], fractions[-1])
            if fractions else '-'))
    by_kind = {}
    for r in rows:
        by_kind.setdefault((r['model'], r['kind']), []).append(r['outcome'] == 'converged')
    lines += ['', 'Converged cold, per kind of case: ' + '; '.join(
        '%s %s %d/%d' % (m, k, sum(v), len(v)) for (m, k), v in sorted(by_kind.items())) + '.']
    return '\n'.join(lines) + '\n'


def main(argv=None):
    """Run the benchmark, print and save the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--quick', action='store_true', help='30 cases instead of 210')
    args = parser.parse_args(argv)
    geometry = ArmGeometry.default()
    count = 30 if args.quick else 210
    cases = make_cases(geometry, np.random.default_rng(2026), count)
    for case in cases:
        case['q'] = rack_lengths_exact(geometry, case['x'])
    models = ('rigid', 'elastic')
    rows = run(geometry, cases, models)
    header = ('Statics from a cold start: %d seeded cases (point loads up to %g N, distributed '
              'loads up to %g N/m, obstacles pushed up to %g m into the arm), each with rigid '
              'and elastic racks; %s, Python %s, numpy %s; %s' % (
                  count, MAX_POINT_LOAD, MAX_DISTRIBUTED, MAX_PUSH, platform.machine(),
                  platform.python_version(), np.__version__, time.strftime('%Y-%m-%d')))
    text = summarize(rows, models, count, header)
    print(text)
    write_results(RESULTS, 'statics_cold', text, rows)
    if not args.quick:
        update_readme_section('statics-cold', text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
