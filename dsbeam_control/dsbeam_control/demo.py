"""The main job on the embedded default arm: simulator and controller, targets, the paper's push.

1. Bring up sim_node and the controller as child processes (loopback DDS, this run's domain).
2. Enable the drives and move to a sequence of tip targets through the controller; measure the
   tip error at the simulator's ground truth.
3. The paper's experiment: racks held, a growing mid-span push (scenes loaded into the
   simulator at run time): the middle yields while the tip keeps its angle and its line.
4. Print a summary, save a plot of the arm shapes (``out/demo_shapes.png``), stop the nodes.
   The whole run is recorded to the rosbag2 bag ``out/demo_bag`` (``dsbeam bag info``).

``--report`` prints the kinematics report of the default arm instead (no ROS).
"""

import argparse
import json
import os
import sys
import time

import numpy as np

from .kinematics import ArmGeometry, make_tier
from .kinematics.tiers import DEFAULT_TIER, TIER_NAMES
from .report import kinematics_report

TARGETS = [  # tip position [m] and pointing direction in dsbeam_base
    ([0.04, 0.0, 0.22], [0.45, 0.0, 1.0]),
    ([0.0, -0.06, 0.20], [0.0, -0.7, 1.0]),
    ([-0.05, 0.03, 0.25], [-0.4, 0.2, 1.0]),
    ([0.0, 0.0, 0.30], [0.0, 0.0, 1.0]),
]
PUSH_FORCES = [0.0, 0.25, 0.5, 1.0, 1.5]   # [N] towards +x at mid-span


def _push_scene(length, force):
    return ('name: mid-span push %.2f N\nloads:\n  - {s: %.6f, force: [%.6f, 0.0, 0.0]}\n'
            'racks: rigid\n' % (force, length / 2, force))


def run_demo(out_dir, timeout=20.0):
    """Run the demo; return a summary dict (also printed) and save the plot."""
    from nav_msgs.msg import Path

    from dsbeam_msgs.msg import ArmState
    from dsbeam_msgs.srv import Command, LoadScene, MoveTo

    from .bringup import Stack
    from .cli.ros_commands import RosClient
    geometry = ArmGeometry.default()
    tier = make_tier('exact_3d')
    bag = os.path.join(out_dir, 'demo_bag')
    _replace_old_bag(bag)
    stack = Stack(sim=True, quiet=True, record=bag)
    client = RosClient('dsbeam_demo')
    summary = {'targets': [], 'push': []}
    shapes = []

    def ground_truth():
        msg = client.latest(ArmState, 'sim_node/arm_state', 5.0)
        path = client.latest(Path, 'sim_node/backbone', 5.0)
        if msg is None or path is None:
            raise RuntimeError('the simulator publishes no arm state')
        p, q = msg.tip_pose.position, msg.tip_pose.orientation
        tip = np.array([p.x, p.y, p.z])
        x, y, z, w = q.x, q.y, q.z, q.w
        direction = np.array([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])
        points = np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z]
                           for s in path.poses])
        return msg, tip, direction, points

    try:
        response, error = client.call(Command, 'drive/enable', Command.Request(), timeout)
        if response is None or not response.success:
            raise RuntimeError('enable failed: %s' % (error or response.message))
        for position, direction in TARGETS:
            request = MoveTo.Request()
            request.goal.type = 1
            t = request.goal.tip_target
            t.position.x, t.position.y, t.position.z = position
            t.direction.x, t.direction.y, t.direction.z = direction
            request.goal.speed_scaling = 1.0
            response, error = client.call(MoveTo, 'controller/move_to', request, timeout)
            if response is None or not response.success:
                summary['targets'].append({'target': position, 'reached': False,
                                           'message': error or response.message})
                continue
            client.spin_until(lambda: False, response.planned_duration + 0.4)
            _, tip, tip_dir, points = ground_truth()
            want = np.array(direction) / np.linalg.norm(direction)
            summary['targets'].append({
                'target': position, 'reached': True,
                'planned_duration_s': round(response.planned_duration, 3),
                'tip_error_m': float(np.linalg.norm(tip - position)),
                'direction_error_rad': float(np.arccos(np.clip(tip_dir @ want, -1, 1)))})
            shapes.append(('target %d' % len(summary['targets']), points))
        # The paper's experiment on a pre-curved arm: racks held, growing mid-span push.
        x_push = np.array([0.3, 0.0, 3.0, 0.0, 0.0])
        request = MoveTo.Request()
        request.goal.type = 0
        request.goal.configuration.length = float(x_push[0])
        request.goal.configuration.a = [float(x_push[1]), float(x_push[2])]
        request.goal.configuration.b = [0.0, 0.0]
        response, error = client.call(MoveTo, 'controller/move_to', request, timeout)
        if response is None or not response.success:
            raise RuntimeError('move for the push failed: %s' % (error or response.message))
        client.spin_until(lambda: False, response.planned_duration + 0.4)
        base = None
        for force in PUSH_FORCES:
            scene = LoadScene.Request(scene_yaml=_push_scene(x_push[0], force))
            response, error = client.call(LoadScene, 'sim_node/load_scene', scene, timeout)
            if response is None or not response.success:
                raise RuntimeError('scene failed: %s' % (error or response.message))
            client.spin_until(lambda: False, 0.3)
            _, tip, tip_dir, points = ground_truth()
            mid = points[len(points) // 2]
            if base is None:
                base = (tip, tip_dir, mid)
            summary['push'].append({
                'force_n': force, 'midpoint_moved_m': float(np.linalg.norm(mid - base[2])),
                'tip_moved_m': float(np.linalg.norm(tip - base[0])),
                'tip_angle_drift_rad': float(np.arccos(np.clip(tip_dir @ base[1], -1, 1)))})
            shapes.append(('push %.2f N' % force, points))
        client.call(LoadScene, 'sim_node/load_scene', LoadScene.Request(scene_yaml='name: free'),
                    timeout)
    finally:
        client.close()
        stack.stop()
    reached = [t for t in summary['targets'] if t['reached']]
    summary['targets_reached'] = '%d/%d' % (len(reached), len(TARGETS))
    summary['max_tip_error_m'] = max((t['tip_error_m'] for t in reached), default=None)
    summary['max_tip_angle_drift_rad'] = max(p['tip_angle_drift_rad'] for p in summary['push'])
    summary['plot'] = _plot(shapes, out_dir, tier, geometry)
    summary['bag'] = bag
    return summary


def _replace_old_bag(bag):
    """Remove the bag of an earlier demo run (only a folder that is one: metadata.yaml)."""
    import shutil
    if os.path.isdir(bag):
        if not os.path.isfile(os.path.join(bag, 'metadata.yaml')):
            raise RuntimeError('%s exists and is not a bag of an earlier demo: move it away' % bag)
        shutil.rmtree(bag)


def _plot(shapes, out_dir, tier, geometry):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(out_dir, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5))
    for name, points in shapes:
        ax = ax2 if name.startswith('push') else ax1
        ax.plot(points[:, 0], points[:, 2], '-', label=name)
        ax.plot(points[-1, 0], points[-1, 2], 'o', color=ax.lines[-1].get_color())
    for ax, title in ((ax1, 'tip targets (x-z view)'),
                      (ax2, 'racks held, growing mid-span push: the middle yields')):
        ax.set_aspect('equal')
        ax.set_xlabel('x [m]')
        ax.set_ylabel('z [m]')
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    path = os.path.join(out_dir, 'demo_shapes.png')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def main(argv=None):
    """Run the demo; return the process exit code."""
    parser = argparse.ArgumentParser(prog='ros2_ws/run demo', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--report', action='store_true', help='kinematics report only')
    parser.add_argument('--tier', default=DEFAULT_TIER, choices=TIER_NAMES)
    parser.add_argument('--out', default='out', help='directory for the plot (default out/)')
    args = parser.parse_args(argv)
    if args.report:
        print(kinematics_report(ArmGeometry.default(), make_tier(args.tier)))
        return 0
    start = time.monotonic()
    try:
        summary = run_demo(args.out)
    except RuntimeError as exc:
        print('demo failed: %s' % exc, file=sys.stderr)
        return 1
    summary['wall_time_s'] = round(time.monotonic() - start, 1)
    print(json.dumps(summary, indent=2))
    ok = summary['targets_reached'] == '%d/%d' % (len(TARGETS), len(TARGETS))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
