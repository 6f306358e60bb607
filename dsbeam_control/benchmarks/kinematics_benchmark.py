#!/usr/bin/env python3
"""Kinematics benchmark: error against a tight reference and time, for every tier and resolution.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/kinematics_benchmark.py [--quick]``.
Writes ``results/kinematics.md`` (table), ``results/kinematics.csv`` and
``results/kinematics_pareto.png`` (log-log error against time) beside this script, and prints
the table. Every figure of dsbeam_control/doc/kinematics.md comes from this script.

The configuration set is fixed and seeded: configurations spread over the whole workspace
(lengths, bends up to the bend limit, planar and 3D) plus the extremes (straight, fully
retracted and extended, strongest bends). Errors are maxima over the set; times are medians of
single calls (and per item of a 10,000-configuration batch where a tier is vectorised).
"""

import argparse
import os
import platform
import sys
import time

import numpy as np
from dsbeam_control.benchmarking import update_readme_section, write_results
from dsbeam_control.kinematics import ArmGeometry, disk_chain, make_tier, racks, shape, solve_ik
from dsbeam_control.kinematics.configuration import (
    boundary_configurations,
    uniform_configurations,
)
from dsbeam_control.kinematics.estimation import configuration_from_racks
from dsbeam_control.kinematics.ik import StartTable, start_table
from dsbeam_control.kinematics.so3 import rotation_angle_between
from dsbeam_control.kinematics.tiers import is_planar

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')


def configuration_set(geometry, count, seed=7):
    """Seeded configurations over the workspace plus the extremes, shape (N, 5)."""
    rng = np.random.default_rng(seed)
    kmax = geometry.max_curvature
    length = rng.uniform(geometry.length_min, geometry.length_max, count)
    a = rng.uniform(-1, 1, (count, 2)) * kmax
    b = rng.uniform(-1, 1, (count, 2)) * kmax / length[:, None]
    planar = rng.random(count) < 0.5
    direction = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
    b[planar] = direction[planar] * rng.uniform(-1, 1, (planar.sum(), 1)) * kmax / length[
        planar, None]
    xs = np.column_stack([length, a, b])
    tip = xs[:, 1:3] + xs[:, 3:5] * length[:, None]
    peak = geometry.rack_circumradius * np.maximum(np.linalg.norm(xs[:, 1:3], axis=1),
                                                   np.linalg.norm(tip, axis=1))
    xs[:, 1:] *= np.minimum(1.0, geometry.bend_limit / np.maximum(peak, 1e-300))[:, None]
    extremes = [[geometry.length_min, 0, 0, 0, 0], [geometry.length_max, 0, 0, 0, 0],
                [geometry.length_max, 0, kmax, 0, 0], [geometry.length_min, kmax, 0, 0, 0],
                [geometry.length_max, -kmax, 0, 2 * kmax / geometry.length_max, 0],
                [geometry.length_max, 1e-12, 0, 0, 0]]
    return np.concatenate([xs, extremes])


def median_call_time(fn, xs, repeats):
    """Median over configurations of the time of one call [s]."""
    times = []
    for x in xs:
        start = time.perf_counter()
        for _ in range(repeats):
            fn(x)
        times.append((time.perf_counter() - start) / repeats)
    return float(np.median(times))


def batch_item_time(fn, xs, repeats=3):
    """Best-of-repeats time of one batched call, per configuration [s]."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn(xs)
        best = min(best, time.perf_counter() - start)
    return best / len(xs)


def reference_values(geometry, xs):
    """Tight reference: adaptive rack quadrature (1e-14 m) and DOP853 tip (rtol 1e-13)."""
    ref_q = np.array([racks.rack_lengths_adaptive(geometry, x, tol=1e-14) for x in xs])
    ref_tip = [shape.tip_pose_3d_adaptive(x, rtol=1e-13) for x in xs]
    return ref_q, ref_tip


def rack_rows(geometry, xs, ref_q, repeats, batch):
    """Rows of rack-length errors and times for every rack tier and resolution."""
    rows = []
    typical = np.array([np.max(np.abs(x[1:3])) * geometry.rack_circumradius <= 0.5 * geometry.
                        bend_limit and np.max(np.abs(x[1:3] + x[3:5] * x[0])) *
                        geometry.rack_circumradius <= 0.5 * geometry.bend_limit for x in xs])
    variants = [('first_order', 'closed form', lambda x: racks.first_order_lengths(geometry, x),
                 lambda xb: racks.first_order_lengths(geometry, xb))]
    for n in (2, 4, 8, 16, 32):
        variants.append(('exact', '%d Gauss nodes' % n,
                         lambda x, n=n: racks.exact_lengths(geometry, x, n),
                         lambda xb, n=n: racks.exact_lengths(geometry, xb, n)))
    for tol in (1e-9, 1e-12):
        variants.append(('exact', 'adaptive, tol %g m' % tol,
                         lambda x, t=tol: racks.rack_lengths_adaptive(geometry, x, t), None))
    variants.append(('disk_chain', 'pitch %g m' % geometry.disk_pitch,
                     lambda x: disk_chain.rack_lengths_disk_chain(geometry, x), None))
    for tier, resolution, single, batched in variants:
        q = np.array([single(x) for x in xs])
        err = np.abs(q - ref_q).max(axis=1)
        # Consistency residual that the tier's rack set shows to the exact model.
        residual = max(abs(configuration_from_racks(geometry, qq, nodes=32,
                                                    validate=False).residual) for qq in q[::7])
        rows.append({
            'quantity': 'racks', 'tier': tier, 'resolution': resolution,
            'rack_error_m': err.max(), 'rack_error_typical_m': err[typical].max(),
            'tip_error_m': '', 'tip_error_rel_L': '', 'tip_angle_error_rad': '',
            'residual_m': residual,
            'time_per_call_s': median_call_time(single, xs[:: max(1, len(xs) // 60)], repeats),
            'time_per_batch_item_s': batch_item_time(batched, batch) if batched else ''})
    return rows


def tip_rows(geometry, xs, ref_tip, repeats, batch):
    """Rows of tip-pose errors and times for every tip tier and resolution."""
    rows = []
    planar_mask = np.array([is_planar(x) for x in xs])
    variants = []
    for n in (6, 12, 24, 48):
        variants.append(('planar', '%d Gauss nodes' % n,
                         lambda x, n=n: shape.tip_pose_planar(x, n),
                         lambda xb, n=n: shape.tip_pose_planar(xb, n)))
    for steps in (8, 16, 32, 48, 64, 128):
        variants.append(('exact_3d', '%d Magnus steps' % steps,
                         lambda x, k=steps: shape.tip_pose_3d(x, k), None))
    variants.append(('exact_3d', 'adaptive DOP853, rtol 1e-8',
                     lambda x: shape.tip_pose_3d_adaptive(x, 1e-8), None))
    variants.append(('disk_chain', 'pitch %g m' % geometry.disk_pitch,
                     lambda x: disk_chain.tip_pose_disk_chain(geometry, x), None))
    for tier, resolution, single, batched in variants:
        poses = [single(x) for x in xs]
        pos_err = np.array([np.linalg.norm(p[0] - r[0]) for p, r in zip(poses, ref_tip,
                                                                     strict=True)])
        ang_err = np.array([rotation_angle_between(p[1], r[1]) for p, r in zip(poses, ref_tip,
                                                                               strict=True)])
        rel = pos_err / xs[:, 0]
        for subset, mask in (('planar configurations', planar_mask),
                             ('all configurations', np.ones(len(xs), bool))):
            if tier == 'planar' or subset == 'all configurations':
                rows.append({
                    'quantity': 'tip (%s)' % subset, 'tier': tier, 'resolution': resolution,
                    'rack_error_m': '', 'rack_error_typical_m': '',
                    'tip_error_m': pos_err[mask].max(), 'tip_error_rel_L': rel[mask].max(),
                    'tip_angle_error_rad': ang_err[mask].max(), 'residual_m': '',
                    'time_per_call_s': median_call_time(single, xs[:: max(1, len(xs) // 60)],
                                                        repeats),
                    'time_per_batch_item_s': batch_item_time(batched, batch) if batched else ''})
    return rows


def ik_rows(geometry, xs, repeats):
    """Warm-start inverse kinematics: convergence, errors and median time per tier."""
    rows = []
    rng = np.random.default_rng(11)
    for tier_name in ('planar', 'exact_3d'):
        tier = make_tier(tier_name)
        subset = [x for x in xs[::4] if (is_planar(x) or tier_name == 'exact_3d')][:40]
        times, pos_errs, dir_errs, converged = [], [], [], 0
        for x in subset:
            p, rot = tier.tip_pose(geometry, x)
            seed = x + rng.normal(scale=1e-3, size=5) * [0.01, 1, 1, 10, 10]
            start = time.perf_counter()
            for _ in range(repeats):
                result = solve_ik(geometry, p, rot[:, 2], tier=tier, seed=seed,
                                  position_tol=1e-6, direction_tol=1e-6)
            times.append((time.perf_counter() - start) / repeats)
            converged += result.converged
            pos_errs.append(result.position_error)
            dir_errs.append(result.direction_error)
        rows.append({'tier': tier_name, 'targets': len(subset), 'converged': converged,
                     'median_time_s': float(np.median(times)),
                     'max_position_error_m': max(pos_errs),
                     'max_direction_error_rad': max(dir_errs)})
    return rows


def turning_angle(x, samples=201):
    """Total angle the backbone's tangent turns through, integral of |u(s)| ds [rad]."""
    s = np.linspace(0.0, x[0], samples)
    speed = np.linalg.norm(x[1:3] + np.outer(s, x[3:5]), axis=1)
    return float(np.sum((speed[1:] + speed[:-1]) / 2 * np.diff(s)))


def cold_ik_sweep(geometry, count):
    """Cold IK (no seed) over ``count`` uniform and ``count`` boundary configurations per tier.

    Returns rows with the converged count and the turning angles of the targets not solved.
    """
    rows = []
    for tier_name in ('planar', 'exact_3d'):
        tier = make_tier(tier_name)
        rng = np.random.default_rng(13)
        xs = np.concatenate([uniform_configurations(geometry, rng, count),
                             boundary_configurations(geometry, rng, count)])
        if tier_name == 'planar':
            xs[:, [2, 4]] = 0.0
        unsolved = []
        for x in xs:
            p, rot = tier.tip_pose(geometry, x)
            result = solve_ik(geometry, p, rot[:, 2], tier=tier, position_tol=1e-6,
                              direction_tol=1e-6)
            if not result.converged:
                unsolved.append(turning_angle(x))
        rows.append({'tier': tier_name, 'count': len(xs), 'converged': len(xs) - len(unsolved),
                     'unsolved_turning_rad': sorted(unsolved),
                     'median_turning_rad': float(np.median([turning_angle(x) for x in xs]))})
    return rows


def cold_ik_rows(geometry, xs, boundary_count):
    """Cold-start inverse kinematics: no seed near the solution, over the set and the boundary.

    Targets: the tip poses of the benchmark's configurations (the planar ones for the planar
    tier) and of ``boundary_count`` seeded configurations on the limits (full or shortest
    length, the bend limit at one or both ends). Starts: no seed at all, and the straight arm
    at 0.2 m as the seed (what the controller passes when its arm is straight: a seed far
    from most solutions). The table of cold starts is built before the timing (its build
    time is reported apart).
    """
    rows = []
    boundary = boundary_configurations(geometry, np.random.default_rng(12), boundary_count)
    for tier_name in ('planar', 'exact_3d'):
        tier = make_tier(tier_name)
        start = time.perf_counter()
        StartTable(geometry, tier)           # a fresh one: start_table's may be built already
        build_s = time.perf_counter() - start
        start_table(geometry, tier)
        targets = [x for x in xs if is_planar(x) or tier_name == 'exact_3d']
        edge = boundary.copy()
        if tier_name == 'planar':
            edge[:, [2, 4]] = 0.0   # planar bending: the planar tier's targets
        for seed_name, seed in (('none', None), ('straight arm', [0.2, 0, 0, 0, 0])):
            for subset, configurations in (('workspace', targets), ('boundary', edge)):
                times, pos_errs, dir_errs, converged, iterations = [], [], [], 0, []
                for x in configurations:
                    p, rot = tier.tip_pose(geometry, x)
                    start = time.perf_counter()
                    result = solve_ik(geometry, p, rot[:, 2], tier=tier, seed=seed,
                                      position_tol=1e-6, direction_tol=1e-6)
                    times.append(time.perf_counter() - start)
                    converged += result.converged
                    iterations.append(result.iterations)
                    pos_errs.append(result.position_error)
                    dir_errs.append(result.direction_error)
                rows.append({'tier': tier_name, 'seed': seed_name, 'targets': subset,
                             'count': len(configurations), 'converged': converged,
                             'median_time_s': float(np.median(times)),
                             'p99_time_s': float(np.percentile(times, 99)),
                             'median_iterations': float(np.median(iterations)),
                             'max_position_error_m': max(pos_errs),
                             'max_direction_error_rad': max(dir_errs),
                             'table_build_s': build_s})
    return rows


def fmt(value, unit=''):
    """Format a table cell (blank when not applicable)."""
    if value == '' or value is None:
        return ''
    if unit == 'us':
        return '%.3g' % (value * 1e6)
    return '%.1e' % value


# The configuration set's near-closed circle (rounded): constant curvature turning by 6.26 rad,
# the tip 1 mm from the base.
LOOP = np.array([0.2045, -18.188, -25.0062, 1.865, 2.5642])


def loop_neighbours(geometry, count, spread=3e-3):
    """Cold IK (no seed) of ``count`` seeded neighbours of LOOP, per tier.

    Each is LOOP with every coordinate perturbed by ``spread`` (relative, normal), its bending
    plane turned about z by a uniform angle, and scaled back inside the bend limit where it
    left it. Returns rows: converged count, median and
    maximum time.
    """
    rows = []
    for tier_name in ('planar', 'exact_3d'):
        tier = make_tier(tier_name)
        rng = np.random.default_rng(21)
        times, converged = [], 0
        for _ in range(count):
            x = LOOP * (1 + spread * rng.standard_normal(5))
            angle = rng.uniform(0, 2 * np.pi)     # one angle: a rotation of the plane
            c, s = np.cos(angle), np.sin(angle)
            turn = np.array([[c, -s], [s, c]])
            x[1:3], x[3:5] = turn @ x[1:3], turn @ x[3:5]
            # Back inside the bend limit where the perturbation pushed an end past it.
            peak = geometry.rack_circumradius * max(np.linalg.norm(x[1:3]),
                                                    np.linalg.norm(x[1:3] + x[3:5] * x[0]))
            x[1:] *= min(1.0, geometry.bend_limit / peak * (1 - 1e-9))
            p, rot = tier.tip_pose(geometry, x)
            start = time.perf_counter()
            result = solve_ik(geometry, p, rot[:, 2], tier=tier, position_tol=1e-6,
                              direction_tol=1e-6)
            times.append(time.perf_counter() - start)
            converged += result.converged
        rows.append({'tier': tier_name, 'count': count, 'converged': converged,
                     'median_time_s': float(np.median(times)), 'max_time_s': max(times)})
    return rows


def write_outputs(rows, ik, cold, sweep, loops, targets, header):
    """Write the CSV and the Markdown table; return the Markdown text."""
    lines = [header, '',
             '| quantity | tier | resolution | rack error [m] | rack error, typical bends [m] '
             '| tip error [m] | tip error / L | tip angle error [rad] | residual [m] '
             '| time per call [us] | time per batch item [us] |',
             '|' + '---|' * 11]
    for r in rows:
        lines.append('| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |' % (
            r['quantity'], r['tier'], r['resolution'], fmt(r['rack_error_m']),
            fmt(r['rack_error_typical_m']), fmt(r['tip_error_m']), fmt(r['tip_error_rel_L']),
            fmt(r['tip_angle_error_rad']), fmt(r['residual_m']),
            fmt(r['time_per_call_s'], 'us'), fmt(r['time_per_batch_item_s'], 'us')))
    lines += ['', 'Inverse kinematics from a warm start (seed perturbed around the solution), '
              'to 1e-6 m and 1e-6 rad:', '',
              '| tier | targets | converged | median time [ms] | max position error [m] '
              '| max direction error [rad] |', '|---|---|---|---|---|---|']
    for r in ik:
        lines.append('| %s | %d | %d | %.3g | %.1e | %.1e |' % (
            r['tier'], r['targets'], r['converged'], r['median_time_s'] * 1e3,
            r['max_position_error_m'], r['max_direction_error_rad']))
    lines += ['', 'Inverse kinematics from a cold start (no seed, or the straight arm as the seed: '
              'far from most solutions), to 1e-6 m and 1e-6 rad, over the set above and over '
              'configurations on the limits; the table of cold starts took %s s to build '
              '(planar tier) and %s s (exact_3d tier):' % tuple(
                  '%.2g' % next(r['table_build_s'] for r in cold if r['tier'] == name)
                  for name in ('planar', 'exact_3d')), '',
              '| tier | seed | targets | count | converged | median time [ms] | p99 time [ms] '
              '| median iterations | max position error [m] | max direction error [rad] |',
              '|---|---|---|---|---|---|---|---|---|---|']
    for r in cold:
        lines.append('| %s | %s | %s | %d | %d | %.3g | %.3g | %g | %.1e | %.1e |' % (
            r['tier'], r['seed'], r['targets'], r['count'], r['converged'],
            r['median_time_s'] * 1e3, r['p99_time_s'] * 1e3, r['median_iterations'],
            r['max_position_error_m'], r['max_direction_error_rad']))
    for r in sweep:
        lines += ['', 'Cold IK of the %s tier (no seed) over %d seeded targets, half inside the '
                  'limits and half on them: %d converged%s (the median target turns through '
                  '%.2f rad).' % (r['tier'], r['count'], r['converged'], (
                      '; not solved: %d, arms curled by %s rad' % (
                          r['count'] - r['converged'], ', '.join(
                              '%.2f' % a for a in r['unsolved_turning_rad'])))
                      if r['unsolved_turning_rad'] else '', r['median_turning_rad'])]
    lines += ['', 'Cold IK near a loop: %d seeded neighbours of the set\'s near-closed circle '
              '(L = %.4g m turning by %.2f rad; each coordinate perturbed by 0.3 %%, the bending '
              'plane turned at random): %s.' % (loops[0]['count'], LOOP[0], turning_angle(LOOP),
                                                '; '.join(
        '%s tier %d converged, median %.3g ms, longest %.3g ms' % (
            r['tier'], r['converged'], r['median_time_s'] * 1e3, r['max_time_s'] * 1e3)
        for r in loops))]
    lines += ['', 'Targets (medians on this machine):', '']
    lines += ['- %s: %s (%s)' % t for t in targets]
    text = '\n'.join(lines) + '\n'
    write_results(RESULTS, 'kinematics', text, rows)
    return text


def plot(rows):
    """Save the log-log Pareto plot (error against time per call)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    for ax, quantity, key, label in (
            (ax1, 'racks', 'rack_error_m', 'max rack length error [m]'),
            (ax2, 'tip (all configurations)', 'tip_error_m', 'max tip position error [m]')):
        groups = {}
        for r in rows:
            if r['quantity'] == quantity:
                groups.setdefault(r['tier'], []).append(r)
            elif quantity.startswith('tip') and r['quantity'] == 'tip (planar configurations)':
                groups.setdefault('planar, on planar shapes only', []).append(r)
        for tier, group in groups.items():
            t = [g['time_per_call_s'] * 1e6 for g in group]
            e = [max(g[key], 1e-17) for g in group]
            ax.loglog(t, e, 'o-', label=tier)
            for g, ti, ei in zip(group, t, e, strict=True):
                ax.annotate(g['resolution'].split(',')[0], (ti, ei), fontsize=6)
        ax.set_xlabel('time per call [us]')
        ax.set_ylabel(label)
        ax.grid(True, which='both', alpha=0.3)
        ax.legend()
    ax1.set_title('configuration -> racks')
    ax2.set_title('configuration -> tip pose (3D configurations included)')
    fig.tight_layout()
    fig.savefig(os.path.join(RESULTS, 'kinematics_pareto.png'), dpi=110)


def main(argv=None):
    """Run the benchmark, print the table and save the figures."""
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)
    parser.add_argument('--quick', action='store_true', help='fewer configurations and repeats')
    args = parser.parse_args(argv)
    geometry = ArmGeometry.default()
    count, repeats = (40, 5) if args.quick else (300, 20)
    xs = configuration_set(geometry, count)
    batch = configuration_set(geometry, 10000, seed=8)
    print('computing the reference for %d configurations ...' % len(xs), file=sys.stderr)
    ref_q, ref_tip = reference_values(geometry, xs)
    rows = rack_rows(geometry, xs, ref_q, repeats, batch)
    rows += tip_rows(geometry, xs, ref_tip, repeats, batch)
    ik = ik_rows(geometry, xs, max(1, repeats // 4))
    print('cold-start inverse kinematics ...', file=sys.stderr)
    cold = cold_ik_rows(geometry, xs, 20 if args.quick else 100)
    sweep = cold_ik_sweep(geometry, 50 if args.quick else 1000)

    def find(quantity, tier, resolution):
        return next(r for r in rows if r['quantity'] == quantity and r['tier'] == tier
                    and r['resolution'] == resolution)
    fo = find('racks', 'first_order', 'closed form')
    ex8 = find('racks', 'exact', '8 Gauss nodes')
    pl = find('tip (planar configurations)', 'planar', '24 Gauss nodes')
    targets = [
        ('first-order configuration-to-racks batch >= 1,000,000 configurations/s',
         '%.3g configurations/s' % (1 / fo['time_per_batch_item_s']),
         'met' if 1 / fo['time_per_batch_item_s'] >= 1e6 else 'NOT met'),
        ('exact planar tip pose within 1e-9 L at <= 50 us per call',
         '%.1e L at %.3g us' % (pl['tip_error_rel_L'], pl['time_per_call_s'] * 1e6),
         'met' if pl['tip_error_rel_L'] <= 1e-9 and pl['time_per_call_s'] <= 50e-6 else 'NOT met'),
        ('exact rack lengths within 1e-9 m with 8 Gauss nodes at typical bends',
         '%.1e m' % ex8['rack_error_typical_m'],
         'met' if ex8['rack_error_typical_m'] <= 1e-9 else 'NOT met'),
    ]
    for r in ik:
        ok = r['median_time_s'] <= 1e-3 and r['converged'] == r['targets']
        targets.append(('IK (%s tier) to 1 um and 1e-6 rad in <= 1 ms median, warm start'
                        % r['tier'], '%.3g ms, %d/%d converged' % (
                            r['median_time_s'] * 1e3, r['converged'], r['targets']),
                        'met' if ok else 'NOT met'))
    for tier_name, limit in (('planar', 1e-3), ('exact_3d', 2e-3)):
        mine = [r for r in cold if r['tier'] == tier_name]
        total, solved = sum(r['count'] for r in mine), sum(r['converged'] for r in mine)
        median = max(r['median_time_s'] for r in mine)
        targets.append(('IK (%s tier) from a cold start to 1 um and 1e-6 rad in <= %g ms median, '
                        'every target converged (workspace and boundary, no seed and a far '
                        'seed)' % (tier_name, limit * 1e3),
                        '%.3g ms (the largest of the four medians), %d/%d converged' % (
                            median * 1e3, solved, total),
                        'met' if median <= limit and solved == total else 'NOT met'))
    header = ('Kinematics benchmark: %d configurations (seeded, plus extremes); %s, Python %s, '
              'numpy %s; %s' % (len(xs), platform.machine(), platform.python_version(),
                                np.__version__, time.strftime('%Y-%m-%d')))
    loops = loop_neighbours(geometry, 10 if args.quick else 40)
    text = write_outputs(rows, ik, cold, sweep, loops, targets, header)
    print(text)
    os.makedirs(RESULTS, exist_ok=True)
    plot(rows)
    if not args.quick:
        update_readme_section('kinematics-benchmark', text)
    print('wrote %s/kinematics.{md,csv} and kinematics_pareto.png' % RESULTS, file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
