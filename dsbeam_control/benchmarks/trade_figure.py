#!/usr/bin/env python3
"""The speed/accuracy trade in one figure: which tier, at which speed.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/trade_figure.py`` after the kinematics and
controller benchmarks (it reads their ``results/kinematics.csv`` and
``results/controller_trades.csv``) and writes ``results/trade.png``:

- left, compute: tip position error of each tier against its time per call (log-log), the
  reference tier's error floor and one encoder count of tip motion for scale;
- right, motion: the tip error while moving and after arriving, against the speed scaling,
  at the simulator's ground truth, and the controller's IK tier at full speed.
"""

import csv
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
ENCODER_TIP_ERROR = 1e-4   # [m] about one encoder count of tip motion at the default arm


def read_csv(name):
    """The rows of ``results/<name>.csv`` as dicts."""
    path = os.path.join(RESULTS, name + '.csv')
    if not os.path.isfile(path):
        raise SystemExit('%s is missing: run the benchmark that writes it first' % path)
    with open(path, newline='') as stream:
        return list(csv.DictReader(stream))


def main():
    """Draw the figure; return 0."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    kinematics = read_csv('kinematics')
    trades = read_csv('controller_trades')
    fig, (compute, motion) = plt.subplots(1, 2, figsize=(12, 4.8))
    tiers = {}
    for r in kinematics:
        if r['quantity'] == 'tip (all configurations)' and r['tier'] != 'planar':
            tiers.setdefault(r['tier'], []).append(r)
        elif r['quantity'] == 'tip (planar configurations)':   # planar is exact only there
            tiers.setdefault('planar (on planar shapes)', []).append(r)
    for tier, group in tiers.items():
        t = [float(g['time_per_call_s']) * 1e6 for g in group]
        e = [max(float(g['tip_error_m']), 1e-12) for g in group]
        compute.loglog(t, e, 'o-', label=tier)
    compute.axhline(ENCODER_TIP_ERROR, color='k', ls=':', lw=1,
                    label='about one encoder count of tip')
    compute.set(xlabel='time per call [us]', ylabel='max tip position error [m]',
                title='compute: tip error against time per call, per tier')
    speeds = sorted((float(r['value']), float(r['max_tracking_tip_error_m']),
                     float(r['max_tip_error_m'])) for r in trades if r['knob'] == 'speed scaling')
    motion.semilogy([s for s, _, _ in speeds], [m for _, m, _ in speeds], 'o-',
                    label='while moving (exact_3d IK)')
    motion.semilogy([s for s, _, _ in speeds], [max(f, 1e-12) for _, _, f in speeds], 's-',
                    label='after arriving')
    for r in trades:
        if r['knob'] == 'controller IK tier':
            drawn, = motion.semilogy([1.0], [float(r['max_tracking_tip_error_m'])], 'x', ms=9,
                                     label='IK tier %s: while moving (x), after (o)'
                                     % r['value'])
            motion.semilogy([1.0], [max(float(r['max_tip_error_m']), 1e-12)], 'o', ms=9,
                            mfc='none', color=drawn.get_color())
    motion.axhline(ENCODER_TIP_ERROR, color='k', ls=':', lw=1)
    motion.set(xlabel='speed scaling (of the rack limits)', ylabel='max tip error [m]',
               title='motion: tip error at the ground truth (one run per point)')
    for ax in (compute, motion):
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = os.path.join(RESULTS, 'trade.png')
    fig.savefig(path, dpi=110)
    print(path)
    return 0


if __name__ == '__main__':
    sys.exit(main())
