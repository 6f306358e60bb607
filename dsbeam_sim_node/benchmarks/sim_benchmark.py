#!/usr/bin/env python3
"""Simulator benchmark: real-time factor of each tier at its rate, and accuracy per scene.

Run: ``ros2_ws/run python dsbeam_sim_node/benchmarks/sim_benchmark.py [--quick]``. Writes
``results/sim.md``, ``results/sim.csv`` and ``results/sim_rtf.png`` beside this script and the
table into dsbeam_sim_node/doc/simulator.md between the sim-benchmark markers.

Real-time factor: simulated seconds per wall-clock second of the simulator's compute loop at
the tier's rate: every period the six servos step and the arm model is evaluated (the full
snapshot: configuration, invariants, tip pose, and under load the statics), with the racks
following a slow smooth motion; the first, cold evaluation is included. Accuracy: tip and
midpoint error of each tier against the highest (elastic statics on a 256-step grid) on the
example scenes, and how closely the per-step configuration stream follows full solves.
"""

import argparse
import os
import platform
import sys
import time

import numpy as np
from dsbeam_control.benchmarking import update_readme_section, write_results
from dsbeam_control.kinematics import (
    ArmGeometry,
    configuration_from_racks,
    make_tier,
    rack_lengths_exact,
)
from dsbeam_control.kinematics.stream import RackStream
from dsbeam_sim_node.arm_model import ArmModel
from dsbeam_sim_node.scene import parse_scene
from dsbeam_sim_node.servo import ServoBank, ServoParameters

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
SCENES = os.path.join(os.path.dirname(HERE), 'scenes')


def motion(geometry, t):
    """Return a slow configuration path (5-vector): L and a bend change over seconds."""
    return np.array([0.22 + 0.03 * np.sin(0.5 * t), 2.0 * np.sin(0.7 * t), 3.0 + np.cos(0.3 * t),
                     0.0, 0.0])


def motion_3d(geometry, t):
    """A slow path that bends out of any one plane (b not parallel to a)."""
    return np.array([0.22 + 0.03 * np.sin(0.5 * t), 2.0 * np.sin(0.7 * t), 3.0 + np.cos(0.3 * t),
                     8.0 * np.cos(0.4 * t), -6.0 + 4.0 * np.sin(0.6 * t)])


def real_time_factor(geometry, scene, rate, seconds, path=motion):
    """Return simulated seconds per wall second, and the wall time per servo step.

    Servos stepped and the arm evaluated at ``rate`` Hz.
    """
    model = ArmModel(geometry, scene)
    servos = ServoBank(ServoParameters(geometry.rack_max_velocity,
                                       geometry.rack_max_acceleration, 0.01,
                                       geometry.encoder_step), rack_lengths_exact(
                                           geometry, path(geometry, 0.0)))
    dt = 1.0 / rate
    steps = int(seconds * rate)
    targets = [rack_lengths_exact(geometry, path(geometry, k * dt)) for k in range(steps)]
    start = time.perf_counter()
    for k in range(steps):
        servos.command(targets[k])
        servos.step(dt)
        model.evaluate(servos.rack)
    wall = time.perf_counter() - start
    return steps * dt / wall, wall / steps


def stream_drift(geometry, seconds, rate=500):
    """The configuration stream against full solves along the benchmark motion.

    Returns (steps, max rack error [m], encoder step [m], max tip error [m], anchors).
    """
    stream = RackStream(geometry)
    tier = make_tier('exact_3d')
    rack_err = tip_err = 0.0
    steps = int(seconds * rate)
    for k in range(steps):
        q = rack_lengths_exact(geometry, motion(geometry, k / rate))
        x = stream.update(q)[0]
        full = configuration_from_racks(geometry, q, nodes=8).x
        rack_err = max(rack_err, float(np.max(np.abs(rack_lengths_exact(geometry, x)
                                                     - rack_lengths_exact(geometry, full)))))
        tip_err = max(tip_err, float(np.linalg.norm(tier.tip_pose(geometry, x)[0]
                                                    - tier.tip_pose(geometry, full)[0])))
    return steps, rack_err, geometry.encoder_step, tip_err, stream.anchors


def shortcut_accuracy(geometry, scene_text, seconds):
    """What the per-step shortcuts cost in accuracy (the figures doc/simulator.md quotes).

    Returns a dict: the 6-step float Magnus tip against the reference tier over seeded 3D
    configurations; along the wrap scene's motion at 100 Hz, the warm-started contact stream
    against cold solves (contact point, force, tip); the 64-step statics grid against 256.
    """
    from dsbeam_control.kinematics import shape
    from dsbeam_control.kinematics.shape import shape_steps
    from dsbeam_control.kinematics.statics import solve_statics
    from dsbeam_sim_node.arm_model import CONTACT_TOL, STATICS_TOL
    rng = np.random.default_rng(7)
    reference = make_tier('reference')
    tip = 0.0
    for _ in range(20):
        length = rng.uniform(geometry.length_min, geometry.length_max)
        x = np.concatenate([[length], rng.uniform(-1, 1, 2) * 12, rng.uniform(-1, 1, 2) * 30])
        try:
            ref = reference.tip_pose(geometry, x)[0]
        except Exception:       # noqa: BLE001 - a draw past the bend limit: skip it
            continue
        tip = max(tip, float(np.linalg.norm(shape.tip_pose_3d(x, shape_steps(x))[0] - ref)))
    contact = parse_scene(scene_text).contact()
    warm, lag, force, tip_c, grid = None, 0.0, 0.0, 0.0, 0.0
    for k in range(int(seconds * 100)):
        q = rack_lengths_exact(geometry, motion(geometry, k / 100))
        warm = solve_statics(geometry, racks=q, contact=contact, initial=warm, tol=STATICS_TOL,
                             contact_tol=CONTACT_TOL)
        if k % 10 == 0:
            cold = solve_statics(geometry, racks=q, contact=contact, tol=STATICS_TOL,
                                 contact_tol=CONTACT_TOL)
            fine = solve_statics(geometry, racks=q, contact=contact, steps=256)
            lag = max(lag, abs(warm.contact_points[0][0] - cold.contact_points[0][0]))
            force = max(force, abs(warm.contact_forces[0] / cold.contact_forces[0] - 1))
            tip_c = max(tip_c, float(np.linalg.norm(warm.tip_position - cold.tip_position)))
            grid = max(grid, float(np.linalg.norm(cold.tip_position - fine.tip_position)))
    return {'tip_error': tip, 'contact_point_lag': lag,
            'contact_force_rel': force, 'contact_tip': tip_c, 'grid_tip': grid}


def _with_physics(text, line):
    """The scene text with its ``physics: auto`` line replaced by ``line`` (refused if absent)."""
    if 'physics: auto\n' not in text:
        raise ValueError('the shipped scene no longer says "physics: auto": update the benchmark')
    return text.replace('physics: auto\n', line)


def accuracy(geometry, scene_text, tiers, samples):
    """Max tip and midpoint error of each tier against the reference tier, over samples."""
    base = parse_scene(scene_text)
    reference = ArmModel(geometry, parse_scene(scene_text + '\nphysics: statics_elastic\n'))
    out = {}
    for tier in tiers:
        model = ArmModel(geometry, parse_scene(scene_text + '\nphysics: %s\n' % tier))
        tip_err, mid_err, used = 0.0, 0.0, 0
        for x in samples:
            q = rack_lengths_exact(geometry, x)
            a, r = model.evaluate(q), reference.evaluate(q)
            if not (a.valid and r.valid):
                continue  # an unsettled solve keeps its last good state: not a comparison
            used += 1
            tip_err = max(tip_err, float(np.linalg.norm(a.tip_position - r.tip_position)))
            ab, rb = model.backbone(a)[0], reference.backbone(r)[0]
            mid = len(ab) // 2
            mid_err = max(mid_err, float(np.linalg.norm(ab[mid] - rb[mid])))
        out[tier] = (tip_err, mid_err, used)
    del base
    return out


def main(argv=None):
    """Run the benchmark, print and save the table."""
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)
    parser.add_argument('--quick', action='store_true')
    args = parser.parse_args(argv)
    g = ArmGeometry.default()
    seconds = 0.2 if args.quick else 1.0
    scenes = {name: open(os.path.join(SCENES, name + '.yaml')).read()
              for name in ('free_space', 'mid_span_push', 'wrap_obstacle')}
    planar_free = scenes['free_space'].replace('planar: false', 'planar: true')
    elastic_push = _with_physics(scenes['mid_span_push'], 'physics: statics_elastic\n')
    # Targets of the issue: free space 10x at 500 Hz, load and contact scenes 1x at 100 Hz (the
    # auto tiers). statics_elastic is the accuracy tier a scene may request: no target; its
    # real-time rate is shown instead.
    cases = [('free_space, 3D motion', 'auto (kinematic, 3D)', scenes['free_space'], 500, 10.0),
             ('free_space, planar motion', 'auto (kinematic, 3D)', scenes['free_space'], 500,
              10.0),
             ('free_space, planar', 'auto (kinematic, planar)', planar_free, 500, 10.0),
             ('mid_span_push', 'auto (statics_rigid)', scenes['mid_span_push'], 100, 1.0),
             ('wrap_obstacle', 'auto (statics_rigid, contact)', scenes['wrap_obstacle'], 100,
              1.0),
             ('mid_span_push', 'statics_elastic (requested)', elastic_push, 100, None),
             ('mid_span_push', 'statics_elastic (requested)', elastic_push, 25, None)]
    rows = []
    for scene_name, tier, text, rate, target in cases:
        scene = parse_scene(text)
        rtf, per_step = real_time_factor(g, scene, rate, seconds,
                                         motion_3d if '3D motion' in scene_name else motion)
        rows.append({'scene': scene_name, 'tier': tier, 'rate_hz': rate,
                     'real_time_factor': rtf, 'target': target,
                     'time_per_step_ms': per_step * 1e3,
                     'met': None if target is None else rtf >= target})
        print('%-22s %-32s %4d Hz  RTF %.3g (target %s)' % (scene_name, tier, rate, rtf, target),
              file=sys.stderr)
    count = 3 if args.quick else 6
    # The wrap scene's post overlaps the straight arm; bent towards it, the backbone would start
    # inside the post and either side is a solution, so its samples are straight arms.
    samples = {'mid_span_push': [motion(g, t) for t in np.linspace(0, 8, count)],
               'wrap_obstacle': [np.array([length, 0, 0, 0, 0])
                                 for length in np.linspace(0.18, 0.25, count)]}
    acc_rows = []
    for name in ('mid_span_push', 'wrap_obstacle'):
        text = _with_physics(scenes[name], '')
        for tier, (tip, mid, used) in accuracy(g, text, ('kinematic', 'statics_rigid'),
                                               samples[name]).items():
            acc_rows.append({'scene': name, 'tier': tier, 'tip_error_m': tip,
                             'midpoint_error_m': mid, 'samples': used})
    lines = ['Simulator benchmark (%s, Python %s, %s): compute loop of sim_node, %g s simulated '
             'per case' % (platform.machine(), platform.python_version(),
                           time.strftime('%Y-%m-%d'), seconds), '',
             '| scene | tier | rate [Hz] | real-time factor | target | time per step [ms] | met |',
             '|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append('| %s | %s | %d | %.3g | %s | %.3g | %s |' % (
            r['scene'], r['tier'], r['rate_hz'], r['real_time_factor'],
            '-' if r['target'] is None else '%g' % r['target'], r['time_per_step_ms'],
            '-' if r['met'] is None else 'yes' if r['met'] else 'NO'))
    lines += ['', 'Accuracy against elastic-rack statics (the highest tier), %d rack sets per '
              'scene:' % count, '',
              '| scene | tier | max tip error [m] | max midpoint error [m] | rack sets compared '
              '(both solves valid) |', '|---|---|---|---|---|']
    for r in acc_rows:
        lines.append('| %s | %s | %.2e | %.2e | %d of %d |' % (
            r['scene'], r['tier'], r['tip_error_m'], r['midpoint_error_m'], r['samples'], count))
    drift = stream_drift(g, 2.0 if not args.quick else 0.4)
    lines += ['', 'Per-step configuration stream (kinematics/stream.py) against a full '
              'least-squares solve at every one of %d steps of the motion at 500 Hz: rack-space '
              'error %.1e m (one encoder count: %.2e m), tip error %.1e m; %d full solves '
              '(anchors).' % drift]
    cut = shortcut_accuracy(g, scenes['wrap_obstacle'], 0.4 if args.quick else 1.0)
    lines += ['', 'Per-step shortcuts: the float Magnus tip (steps chosen per configuration) '
              'is within %(tip_error).1e m of the reference over seeded 3D configurations; on the '
              'wrap scene the warm-started contact stream differs from cold solves by at most '
              '%(contact_point_lag).1e m of contact point, %(contact_force_rel).1e of the contact '
              'force and %(contact_tip).1e m at the tip, while the 64-step statics grid itself '
              'differs from a 256-step one by %(grid_tip).1e m at the tip.' % cut]
    text = '\n'.join(lines) + '\n'
    write_results(RESULTS, 'sim', text, rows)
    print(text)
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4))
    labels = ['%s\n%s\n%d Hz' % (r['scene'], r['tier'], r['rate_hz']) for r in rows]
    ax.bar(range(len(rows)), [r['real_time_factor'] for r in rows], color='tab:blue')
    with_target = [(i, r['target']) for i, r in enumerate(rows) if r['target'] is not None]
    ax.scatter([i for i, _ in with_target], [t for _, t in with_target], color='tab:red',
               zorder=3, label='target')
    ax.set_yscale('log')
    ax.set_xticks(range(len(rows)), labels, fontsize=6)
    ax.set_ylabel('real-time factor')
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(RESULTS, 'sim_rtf.png'), dpi=110)
    if not args.quick:
        update_readme_section('sim-benchmark', text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
