#!/usr/bin/env python3
"""The paper's open question: what sets the tip / centre stiffness ratio (the disk models).

Run: ``ros2_ws/run python dsbeam_control/benchmarks/stiffness_study.py [--quick]``.
Writes ``results/stiffness_study.md``, ``results/stiffness_study.csv`` and the figure
``dsbeam_control/doc/stiffness_study.png``; full runs also put the tables into
``dsbeam_control/doc/stiffness.md`` between the stiffness-study markers. Every sweep runs on a
local Dask cluster (``dsbeam design``'s engine).

Studies (in-plane stiffness at the tip and at s = L / 2; the paper measured 2.13 and
0.18 N/mm, ratio 11.8; a cantilever gives 1/8):

1. offset / diameter: the prototype layout (two triads, rod_offset a0) and the stack's triangle
   (rack_circumradius rho), rod diameter 1 mm, L = 0.3 m, pitch 10 mm, ideal holes;
2. disk count N = 2 to 100 at the prototype's a0 = 10 mm, d = 1 mm;
3. hole clearance 0 to 0.5 d: the secant stiffness under 0.1 N and under 1 N;
4. joint bending stiffness (the rolling joints' own, per joint);
5. joint torsional stiffness (3D model: the joints free to twist against it, the paper's
   "torsionally rigid coupling" as its limit), the prototype and the triangle: straight, the
   in-plane ratio and the twist stiffness at the tip; bent in the y-z plane (a = -5 1/m), the
   stiffness across the bending plane (along x) at the tip and the centre, and their ratio;
6. the prototype families: L, d and a0 that give the measured ratio, and the centre stiffness
   they then have (NiTi at 75 GPa), against the measured 180 N/m.

Studies 1 to 4 and 6 are planar (exact for these in-plane questions, and cheaper); study 5
needs twist, which only the 3D model has (``dsbeam design`` chooses it by itself).
"""

import argparse
import json
import logging
import os
import sys
import tempfile

import numpy as np
from dsbeam_control.benchmarking import update_readme_section, write_results
from dsbeam_control.design_study import (
    CANTILEVER_RATIO,
    PAPER_RATIO,
    Progress,
    design_key,
    run_sweep,
)

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
FIGURE = os.path.join(os.path.dirname(HERE), 'doc', 'stiffness_study.png')
PAPER_CENTRE, PAPER_TIP = 180.0, 2130.0       # [N/m]
PROTOTYPE = {'layout': 'prototype', 'length': 0.3, 'body_length': 0.3, 'disk_pitch': 0.01,
             'rod_offset': 0.01, 'rod_diameter': 1e-3}
TRIANGLE = {'layout': 'triangle', 'length': 0.3, 'body_length': 0.4, 'disk_pitch': 0.01,
            'rod_diameter': 1e-3}


def sweep(label, base, axis, values, scheduler, probe_force=0.1, extra=None):
    """Run one sweep (a list of design mappings) on the cluster; its result lines."""
    designs = []
    for index, value in enumerate(values):
        mapping = {**base, **(extra(value) if extra else {axis: value})}
        designs.append((index, design_key(mapping, probe_force), mapping))
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, 'out.jsonl')
        run_sweep(designs, probe_force, out, scheduler=scheduler,
                  progress=Progress(label=label))
        with open(out) as stream:
            return [json.loads(t) for t in stream]


def ratio_rows(lines, name, x_of):
    """Table rows (study, x, tip, centre, ratio or error) of a sweep's result lines."""
    rows = []
    for line in lines:
        row = {'study': name, 'x': x_of(line['design'])}
        if 'error' in line:
            row['error'] = line['error']
        else:
            row.update({k: line[k] for k in ('tip_stiffness', 'centre_stiffness', 'ratio',
                                             'twist_stiffness') if k in line})
        rows.append(row)
    return rows


def families(lines):
    """Per (L, d): the a0 where the ratio is the paper's (log interpolation), its centre."""
    groups = {}
    for line in lines:
        if 'ratio' not in line:
            continue
        d = line['design']
        groups.setdefault((d['length'], d['rod_diameter']), []).append(
            (d['rod_offset'], line['ratio'], line['centre_stiffness'], line['tip_stiffness']))
    out = []
    for (length, diameter), points in sorted(groups.items()):
        points.sort()
        a0, ratio, centre, tip = (np.array(v) for v in zip(*points, strict=True))
        if not ratio.min() <= PAPER_RATIO <= ratio.max():
            out.append({'length': length, 'diameter': diameter, 'offset': None})
            continue
        order = np.argsort(ratio)
        at = np.log(PAPER_RATIO)
        offset = float(np.exp(np.interp(at, np.log(ratio[order]), np.log(a0[order]))))
        centre_at = float(np.exp(np.interp(at, np.log(ratio[order]), np.log(centre[order]))))
        tip_at = float(np.exp(np.interp(at, np.log(ratio[order]), np.log(tip[order]))))
        out.append({'length': length, 'diameter': diameter, 'offset': offset,
                    'centre': centre_at, 'tip': tip_at})
    return out


def plot(studies, family, path):
    """The study figure: ratio panels and the prototype families' centre stiffness."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 5, figsize=(22, 4.0))
    for (title, xlabel, series), ax in zip(studies, axes, strict=False):
        for label, rows in series:
            good = [r for r in rows if 'ratio' in r]
            ax.plot([r['x'] for r in good], [r['ratio'] for r in good], 'o-', ms=3,
                    label=label)
        ax.axhline(PAPER_RATIO, color='tab:red', ls='--', lw=1, label='paper (11.8)')
        ax.axhline(CANTILEVER_RATIO, color='tab:gray', ls=':', lw=1, label='cantilever (1/8)')
        ax.set_yscale('log')
        if 'torsional' in title:
            ax.set_xscale('log')
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel('tip / centre stiffness')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7)
    ax = axes[4]
    for diameter in sorted({f['diameter'] for f in family}):
        pts = [f for f in family if f['diameter'] == diameter and f['offset'] is not None]
        ax.plot([f['length'] for f in pts], [f['centre'] for f in pts], 'o-', ms=3,
                label='d = %.2g mm' % (diameter * 1e3))
    ax.axhline(PAPER_CENTRE, color='tab:red', ls='--', lw=1, label='paper centre (180 N/m)')
    ax.set_yscale('log')
    ax.set_title('prototype designs with the paper\'s ratio', fontsize=10)
    ax.set_xlabel('L [m]')
    ax.set_ylabel('centre stiffness there [N/m]')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    """Run the studies on a local cluster; write results, figure and docs (full runs)."""
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='coarse sweeps; the docs and the figure are not updated')
    args = parser.parse_args(argv)
    from distributed import LocalCluster
    n = 5 if args.quick else 12
    with LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1, processes=True,
                      host='127.0.0.1', dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster:
        address = cluster.scheduler_address
        ratios = list(np.geomspace(2, 40, n))
        proto_offset = sweep('offset (prototype)', PROTOTYPE, 'rod_offset',
                             [r * 1e-3 for r in ratios], address)
        tri_offset = sweep('offset (triangle)', TRIANGLE, 'rack_circumradius',
                           [r * 1e-3 / 2 for r in ratios], address)
        counts = sorted({int(round(v)) for v in np.geomspace(2, 100, n + 4)})
        unpitched = {k: v for k, v in PROTOTYPE.items() if k != 'disk_pitch'}
        proto_count = sweep('disk count', unpitched, 'disk_count', counts, address)
        clear = list(np.linspace(0, 0.5e-3, n // 2 + 2))
        clear_low = sweep('clearance, 0.1 N', PROTOTYPE, 'hole_clearance', clear, address)
        clear_high = sweep('clearance, 1 N', PROTOTYPE, 'hole_clearance', clear, address,
                           probe_force=1.0)
        joints = [0.0] + list(np.geomspace(1e-4, 1.0, n - 1))
        joint = sweep('joint stiffness', PROTOTYPE, 'joint_bending_stiffness', joints, address)
        torsions = list(np.geomspace(1e-4, 10.0, n - 1)) + [None]
        # All in 3D (the rigid joints too), so that the sweep compares one model with itself.
        twist_proto = sweep('joint torsion (prototype)', {**PROTOTYPE, 'statics': '3d'},
                            'joint_torsion_stiffness', torsions, address)
        twist_tri = sweep('joint torsion (triangle)', {**TRIANGLE, 'statics': '3d'},
                          'joint_torsion_stiffness', torsions, address)
        bent_proto = sweep('joint torsion, bent (prototype)',
                           {**PROTOTYPE, 'statics': '3d', 'a': [BENT, 0.0]},
                           'joint_torsion_stiffness', torsions, address)
        bent_tri = sweep('joint torsion, bent (triangle)',
                         {**TRIANGLE, 'statics': '3d', 'a': [BENT, 0.0]},
                         'joint_torsion_stiffness', torsions, address)
        grid = [(length, d, a0) for length in np.linspace(0.15, 0.35, 5)
                for d in (0.5e-3, 0.8e-3, 1.0e-3, 1.2e-3, 1.5e-3)
                for a0 in np.geomspace(2e-3, 5e-2, 10 if args.quick else 16)]
        family_lines = sweep('families', PROTOTYPE, None, grid, address, extra=lambda v: {
            'length': float(v[0]), 'body_length': float(v[0]), 'rod_diameter': float(v[1]),
            'rod_offset': float(v[2])})
    rows = (ratio_rows(proto_offset, 'offset/d prototype',
                       lambda d: d['rod_offset'] / d['rod_diameter'])
            + ratio_rows(tri_offset, 'offset/d triangle',
                         lambda d: 2 * d['rack_circumradius'] / d['rod_diameter'])
            + ratio_rows(proto_count, 'disk count', lambda d: d['disk_count'])
            + ratio_rows(clear_low, 'clearance/d at 0.1 N',
                         lambda d: d['hole_clearance'] / d['rod_diameter'])
            + ratio_rows(clear_high, 'clearance/d at 1 N',
                         lambda d: d['hole_clearance'] / d['rod_diameter'])
            + ratio_rows(joint, 'joint stiffness [N m/rad]',
                         lambda d: d['joint_bending_stiffness'])
            + ratio_rows(twist_proto, 'joint torsion prototype', _torsion)
            + ratio_rows(twist_tri, 'joint torsion triangle', _torsion)
            + across_rows(bent_proto, 'bent across, prototype')
            + across_rows(bent_tri, 'bent across, triangle'))
    family = families(family_lines)
    text = report(rows, family)
    print(text)
    write_results(RESULTS, 'stiffness_study', text, rows + [
        {'study': 'family', **f} for f in family])
    if not args.quick:
        def of(study):
            return [r for r in rows if r['study'] == study]
        studies = [('what sets the ratio', 'offset / rod diameter',
                    [('prototype (a0 / d)', of('offset/d prototype')),
                     ('triangle (2 rho / d)', of('offset/d triangle'))]),
                   ('disk count (prototype, a0 = 10 d)', 'exposed disks N',
                    [('ideal holes', of('disk count'))]),
                   ('hole clearance (secant)', 'clearance / rod diameter',
                    [('0.1 N', of('clearance/d at 0.1 N')), ('1 N', of('clearance/d at 1 N'))]),
                   ('joint torsional stiffness (3D; right: rigid)', 'per joint [N m/rad]',
                    [('prototype, straight, in plane', of('joint torsion prototype')),
                     ('triangle, straight, in plane', of('joint torsion triangle')),
                     ('prototype, bent, across', of('bent across, prototype')),
                     ('triangle, bent, across', of('bent across, triangle'))])]
        plot(studies, family, FIGURE)
        page = update_readme_section('stiffness-study', text)
        print('stiffness study: the tables are in %s, the figure %s' % (page, FIGURE),
              file=sys.stderr)
    return 0


BENT = -5.0             # [1/m] the bent arm of the torsion study: 1.5 rad at L = 0.3 m


def across_rows(lines, name):
    """Rows of a bent torsion sweep: the stiffness across the bending plane (x) as the ratio."""
    rows = []
    for line in lines:
        row = {'study': name, 'x': _torsion(line['design'])}
        if 'error' in line:
            row['error'] = line['error']
        else:
            row.update({'tip_stiffness': line['out_of_plane_tip_stiffness'],
                        'centre_stiffness': line['out_of_plane_centre_stiffness'],
                        'ratio': line['out_of_plane_ratio'],
                        'twist_stiffness': line['twist_stiffness']})
        rows.append(row)
    return rows


def _torsion(design):
    """The x of a torsion study: the joint's torsional stiffness, 1e3 standing for rigid."""
    value = design.get('joint_torsion_stiffness')
    return RIGID_SHOWN if value is None else value


RIGID_SHOWN = 1e3       # where the plot and the table put the torsionally rigid joints


def _twist_table(rows, study, header):
    lines = ['| %s | tip [N/m] | centre [N/m] | ratio | twist at the tip [N m/rad] |' % header,
             '| ---: | ---: | ---: | ---: | ---: |']
    for r in rows:
        if r['study'] != study:
            continue
        shown = 'rigid' if r['x'] == RIGID_SHOWN else '%.3g' % r['x']
        if 'error' in r:
            lines.append('| %s | refused: %s | | | |' % (shown, r['error'][:60]))
            continue
        twist = r.get('twist_stiffness')
        lines.append('| %s | %.4g | %.4g | %.4g | %s |' % (
            shown, r['tip_stiffness'], r['centre_stiffness'], r['ratio'],
            'rigid' if twist is None else '%.4g' % twist))
    return lines


def _table(rows, study, header):
    lines = ['| %s | tip [N/m] | centre [N/m] | ratio |' % header, '| ---: | ---: | ---: | ---: |']
    for r in rows:
        if r['study'] != study:
            continue
        if 'error' in r:
            lines.append('| %.3g | refused: %s | | |' % (r['x'], r['error'][:60]))
        else:
            lines.append('| %.3g | %.4g | %.4g | %.3g |' % (r['x'], r['tip_stiffness'],
                                                            r['centre_stiffness'], r['ratio']))
    return lines


def report(rows, family):
    """The Markdown tables of every study."""
    out = []
    for study, header in (('offset/d prototype', 'a0 / d (prototype)'),
                          ('offset/d triangle', '2 rho / d (triangle)'),
                          ('disk count', 'disks N'),
                          ('clearance/d at 0.1 N', 'clearance / d, 0.1 N'),
                          ('clearance/d at 1 N', 'clearance / d, 1 N'),
                          ('joint stiffness [N m/rad]', 'joint stiffness [N m/rad]')):
        out += _table(rows, study, header) + ['']
    for study, header in (('joint torsion prototype', 'joint torsion, prototype'),
                          ('joint torsion triangle', 'joint torsion, triangle')):
        out += _twist_table(rows, study, header) + ['']
    out += ['Bent in the y-z plane (a = %g 1/m), loaded across it (along x): tip and centre '
            'stiffness along x.' % BENT, '']
    for study, header in (('bent across, prototype', 'joint torsion, prototype bent'),
                          ('bent across, triangle', 'joint torsion, triangle bent')):
        out += _twist_table(rows, study, header) + ['']
    out += ['Prototype designs with the measured ratio (%.1f): the rod offset a0 that gives it '
            'and the stiffness the design then has (measured: centre 180, tip 2130 N/m).'
            % PAPER_RATIO, '', '| L [m] | d [mm] | a0 [mm] | a0 / d | centre [N/m] | '
            'tip [N/m] |', '| ---: | ---: | ---: | ---: | ---: | ---: |']
    for f in family:
        if f['offset'] is None:
            out.append('| %.3g | %.2g | not reached | | | |' % (f['length'], f['diameter'] * 1e3))
        else:
            out.append('| %.3g | %.2g | %.3g | %.3g | %.4g | %.4g |' % (
                f['length'], f['diameter'] * 1e3, f['offset'] * 1e3,
                f['offset'] / f['diameter'], f['centre'], f['tip']))
    return '\n'.join(out) + '\n'


if __name__ == '__main__':
    sys.exit(main())
