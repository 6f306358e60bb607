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
from .kinematics.so3 import matrix_from_quaternion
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


class _DemoRun:
    """The demo's steps against a running stack, through one client."""

    def __init__(self, client, timeout):
        self.client, self.timeout = client, timeout
        self.summary = {'targets': [], 'push': []}
        self.figure = {'targets': [], 'push': [], 'line': None}

    def call(self, srv, name, request, what):
        """Call a service; the response, or RuntimeError naming ``what`` failed."""
        response, error = self.client.call(srv, name, request, self.timeout)
        if response is None or not response.success:
            raise RuntimeError('%s failed: %s' % (what, error or response.message))
        return response

    def ground_truth(self):
        """The simulator's arm state, tip position, tip direction and backbone points."""
        from nav_msgs.msg import Path

        from dsbeam_msgs.msg import ArmState
        msg = self.client.latest(ArmState, 'sim_node/arm_state', 5.0)
        path = self.client.latest(Path, 'sim_node/backbone', 5.0)
        if msg is None or path is None:
            raise RuntimeError('the simulator publishes no arm state')
        p, q = msg.tip_pose.position, msg.tip_pose.orientation
        direction = matrix_from_quaternion(q.x, q.y, q.z, q.w)[:, 2]
        points = np.array([[s.pose.position.x, s.pose.position.y, s.pose.position.z]
                           for s in path.poses])
        return msg, np.array([p.x, p.y, p.z]), direction, points

    def reach_targets(self):
        """Move to each tip target; record the ground truth's tip and direction errors."""
        from dsbeam_msgs.srv import MoveTo
        for position, direction in TARGETS:
            request = MoveTo.Request()
            request.goal.type = 1
            t = request.goal.tip_target
            t.position.x, t.position.y, t.position.z = position
            t.direction.x, t.direction.y, t.direction.z = direction
            request.goal.speed_scaling = 1.0
            response, error = self.client.call(MoveTo, 'controller/move_to', request,
                                               self.timeout)
            if response is None or not response.success:
                self.summary['targets'].append({'target': position, 'reached': False,
                                                'message': error or response.message})
                continue
            self.client.spin_until(lambda: False, response.planned_duration + 0.4)
            _, tip, tip_dir, points = self.ground_truth()
            want = np.array(direction) / np.linalg.norm(direction)
            self.summary['targets'].append({
                'target': position, 'reached': True,
                'planned_duration_s': round(response.planned_duration, 3),
                'tip_error_m': float(np.linalg.norm(tip - position)),
                'direction_error_rad': float(np.arccos(np.clip(tip_dir @ want, -1, 1)))})
            self.figure['targets'].append((np.array(position), want, points))

    def push(self):
        """The paper's experiment on a pre-curved arm: racks held, growing mid-span push."""
        from dsbeam_msgs.srv import LoadScene, MoveTo
        x_push = np.array([0.3, 0.0, 3.0, 0.0, 0.0])
        request = MoveTo.Request()
        request.goal.type = 0
        request.goal.configuration.length = float(x_push[0])
        request.goal.configuration.a = [float(x_push[1]), float(x_push[2])]
        request.goal.configuration.b = [0.0, 0.0]
        response = self.call(MoveTo, 'controller/move_to', request, 'move for the push')
        self.client.spin_until(lambda: False, response.planned_duration + 0.4)
        base = None
        for force in PUSH_FORCES:
            self.call(LoadScene, 'sim_node/load_scene',
                      LoadScene.Request(scene_yaml=_push_scene(x_push[0], force)), 'scene')
            self.client.spin_until(lambda: False, 0.3)
            msg, tip, tip_dir, points = self.ground_truth()
            mid = points[len(points) // 2]
            if base is None:
                base = (tip, tip_dir, mid)
                line = msg.mean_angle_line
                self.figure['line'] = np.array([line.x, line.y, line.z])
            self.summary['push'].append({
                'force_n': force, 'midpoint_moved_m': float(np.linalg.norm(mid - base[2])),
                'tip_moved_m': float(np.linalg.norm(tip - base[0])),
                'tip_angle_drift_rad': float(np.arccos(np.clip(tip_dir @ base[1], -1, 1)))})
            self.figure['push'].append((force, points, tip))
        self.client.call(LoadScene, 'sim_node/load_scene',
                         LoadScene.Request(scene_yaml='name: free'), self.timeout)


def run_demo(out_dir, timeout=20.0):
    """Run the demo; return a summary dict (also printed) and save the plot."""
    from dsbeam_msgs.srv import Command

    from .bringup import Stack
    from .cli.ros_commands import RosClient
    bag = os.path.join(out_dir, 'demo_bag')
    _replace_old_bag(bag)
    stack = Stack(sim=True, quiet=True, record=bag)
    client = RosClient('dsbeam_demo')
    run = _DemoRun(client, timeout)
    try:
        run.call(Command, 'drive/enable', Command.Request(), 'enable')
        run.reach_targets()
        run.push()
    finally:
        client.close()
        stack.stop()
    summary = run.summary
    reached = [t for t in summary['targets'] if t['reached']]
    summary['targets_reached'] = '%d/%d' % (len(reached), len(TARGETS))
    summary['max_tip_error_m'] = max((t['tip_error_m'] for t in reached), default=None)
    summary['max_tip_angle_drift_rad'] = max(p['tip_angle_drift_rad'] for p in summary['push'])
    summary['plot'] = _plot(run.figure, out_dir)
    summary['bag'] = bag
    return summary


def _replace_old_bag(bag):
    """Remove the bag of an earlier demo run (only a folder that is one: metadata.yaml)."""
    import shutil
    if os.path.isdir(bag):
        if not os.path.isfile(os.path.join(bag, 'metadata.yaml')):
            raise RuntimeError('%s exists and is not a bag of an earlier demo: move it away' % bag)
        shutil.rmtree(bag)


def _plot(figure, out_dir):
    """The demo figure: the arm at its 3D targets, and the paper's push with its tip line."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(out_dir, exist_ok=True)
    mm = 1e3
    fig = plt.figure(figsize=(15, 5.2))
    ax3 = fig.add_subplot(1, 3, 1, projection='3d')
    for k, (target, direction, points) in enumerate(figure['targets']):
        line, = ax3.plot(*(points * mm).T, '-', lw=2, label='target %d' % (k + 1))
        ax3.scatter(*(target * mm), color=line.get_color(), marker='x', s=40)
        ax3.quiver(*(target * mm), *(direction * 30), color=line.get_color(), lw=1)
    ax3.set(xlabel='x [mm]', ylabel='y [mm]', zlabel='z [mm]',
            title='tip targets: position (x) and pointing direction (arrow)')
    ax3.set_box_aspect((1, 1, 1.4))
    ax3.legend(fontsize=7)
    push, zoom = fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)
    line = figure['line']
    tips = np.array([tip for _, _, tip in figure['push']]) if figure['push'] else np.zeros((0, 3))
    for force, points, _ in figure['push']:
        drawn, = push.plot(points[:, 0] * mm, points[:, 2] * mm, '-', label='%.2f N' % force)
        mid = points[len(points) // 2]
        if force > 0:      # the push at mid-span, towards +x, its length in proportion
            push.annotate('', xy=(mid[0] * mm, mid[2] * mm),
                          xytext=((mid[0] - 0.02 * force) * mm, mid[2] * mm),
                          arrowprops={'arrowstyle': '->', 'color': drawn.get_color()})
    if line is not None and len(tips):
        reach = 1.15 * float(tips[0] @ line)
        for ax in (push, zoom):
            ax.plot([0, reach * line[0] * mm], [0, reach * line[2] * mm], 'k--', lw=1,
                    label='mean-angle line through the base')
    for ax in (push, zoom):
        ax.plot(tips[:, 0] * mm, tips[:, 2] * mm, 'ko', ms=4, mfc='none', label='tip')
        ax.set_aspect('equal', adjustable='datalim')
        ax.set_xlabel('x [mm]')
        ax.set_ylabel('z [mm]')
        ax.grid(alpha=0.3)
    if len(tips):
        centre, half = tips.mean(axis=0) * mm, max(0.5, np.ptp(tips, axis=0).max() * mm)
        zoom.set_xlim(centre[0] - half, centre[0] + half)
        zoom.set_ylim(centre[2] - half, centre[2] + half)
    push.set_title('racks held, growing mid-span push: the middle yields', fontsize=9)
    zoom.set_title('zoom on the tip: it stays on the mean-angle line', fontsize=9)
    push.legend(fontsize=7)
    path = os.path.join(out_dir, 'demo_shapes.png')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None):
    """Run the demo; return the process exit code."""
    parser = argparse.ArgumentParser(allow_abbrev=False, prog='ros2_ws/run demo',
                                     description=__doc__,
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
