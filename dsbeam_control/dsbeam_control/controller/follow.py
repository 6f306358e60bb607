"""The follow_trajectory action: task-space waypoints with times, one segment after another.

Every waypoint is checked before motion (finite, inside the limits, reachable through inverse
kinematics, times strictly increasing, each segment feasible within its time slot at the rack
limits); then each segment is a timed move (Ruckig with a minimum duration) from the state the
previous one left, with feedback while it runs.
"""

import math
import time

import numpy as np
import ruckig
from rclpy.task import Future

from dsbeam_msgs.action import FollowTaskTrajectory
from dsbeam_msgs.msg import ErrorCode, TaskGoal

from ..kinematics import KinematicsError, rack_lengths_exact
from ..kinematics.configuration import check_configuration
from ..ros_msgs import configuration_msg, configuration_vector, seconds
from ..spinning import AwakeDeadline
from .core import Mode, Outcome, solve_tip_goal

_POLL = 0.02  # [s] feedback and completion checks
# The waypoint check (inverse kinematics for each) runs in the control loop's thread: it hands
# the thread back to the executor after this long, so the command stream never stalls.
_CHECK_SLICE = 0.004  # [s]
_MAX_TOLERANCE = 10.0  # [s] and [m]: far above any meaningful goal tolerance
# The final tip error is measured after SETTLE_MIN, once every rack is within SETTLE_COUNTS
# encoder counts of the held command (the CLI's "reached"), or after SETTLE_MAX more.
SETTLE_MIN, SETTLE_MAX, SETTLE_COUNTS = 0.2, 2.0, 3.0   # [s], [s], [1]


def _settled(node):
    """Whether the newest estimate has every rack within SETTLE_COUNTS of the command."""
    snapshot = node.latest_snapshot
    return snapshot is not None and np.max(np.abs(
        snapshot.racks - node.core.command_position)) <= (
        SETTLE_COUNTS * node.geometry.encoder_step)


def _pause(node):
    """A Future that a one-shot timer completes: lets the executor run the control cycle."""
    future = Future()
    timer = None

    def fire():
        node.destroy_timer(timer)
        if not future.done():
            future.set_result(True)
    timer = node.create_timer(0.0005, fire)
    return future


async def _waypoint_configurations(node, waypoints):
    """Configurations of the waypoints (IK chained from the current configuration).

    Inverse kinematics runs in the controller's worker process; configuration waypoints are
    checked here, handing the thread back to the control loop every ``_CHECK_SLICE``.
    """
    seed = node.core.config
    out = []
    slice_start = time.monotonic()
    for k, wp in enumerate(waypoints):
        if time.monotonic() - slice_start > _CHECK_SLICE:
            await _pause(node)
            slice_start = time.monotonic()
        goal = wp.goal
        if goal.type == TaskGoal.TYPE_CONFIGURATION:
            x = configuration_vector(goal.configuration)
            check_configuration(node.geometry, x)
        elif goal.type == TaskGoal.TYPE_TIP_TARGET:
            p, d = goal.tip_target.position, goal.tip_target.direction
            result = await node.solve_on_worker(solve_tip_goal, node.geometry,
                                                node.core.ik_tier, [p.x, p.y, p.z],
                                                [d.x, d.y, d.z], seed)
            if isinstance(result, Outcome):
                raise KinematicsError('waypoint %d: %s' % (k, result.message))
            if not result.converged:
                raise KinematicsError('waypoint %d is unreachable: %s' % (k, result.message))
            x = result.x
            slice_start = time.monotonic()
        else:
            raise KinematicsError('waypoint %d has goal type %d; use 0 or 1' % (k, goal.type))
        out.append(x)
        seed = x
    return out


def _segment_minimum_times(node, configurations, scaling):
    """Shortest rest-to-rest time of each segment, planned as the core plans it [s]."""
    velocity, acceleration, jerk = node.core.planning_limits(scaling)
    otg = ruckig.Ruckig(6)
    times = []
    start = node.core.command_position
    for x in configurations:
        target = rack_lengths_exact(node.geometry, x)
        inp = ruckig.InputParameter(6)
        inp.current_position, inp.target_position = start.tolist(), target.tolist()
        inp.max_velocity = [velocity] * 6
        inp.max_acceleration = [acceleration] * 6
        inp.max_jerk = [jerk] * 6
        trajectory = ruckig.Trajectory(6)
        try:
            result = otg.calculate(inp, trajectory)
        except (ValueError, RuntimeError):
            result = ruckig.Result.Error
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise KinematicsError('no rack trajectory to waypoint %d (Ruckig)' % len(times))
        times.append(trajectory.duration)
        start = target
    return times


def _wait(node, done, on_tick, timeout):
    """A Future that a timer completes when ``done()`` holds or ``timeout`` [s] passes.

    The timeout is awake time: a stall of this process (a loaded machine) does not spend it.
    """
    future = Future()
    deadline = AwakeDeadline(timeout)

    def check():
        if future.done():
            return
        on_tick()
        if done():
            future.set_result(True)
        elif deadline.expired():
            future.set_result(False)
    timer = node.create_timer(_POLL, check)
    future.add_done_callback(lambda _: node.destroy_timer(timer))
    return future


def _tolerance(name, value, default):
    if not (math.isfinite(value) and 0 <= value <= _MAX_TOLERANCE):
        return Outcome(False, ErrorCode.INVALID_INPUT, '%s must be in [0, %g] (0: the default '
                       '%g), got %r' % (name, _MAX_TOLERANCE, default, value))
    return value or default


def check_goal(node, goal, now):
    """Cheap checks of a FollowTaskTrajectory goal before any inverse kinematics.

    Returns (times, speed scaling, time tolerance, tip tolerance) or the refusal Outcome.
    """
    count = len(goal.waypoints)
    if not 1 <= count <= node.max_waypoints:
        return Outcome(False, ErrorCode.INVALID_INPUT, 'a trajectory needs 1 to %d waypoints '
                       '(max_waypoints), got %d' % (node.max_waypoints, count))
    scaling = node.core.check_timing(goal.speed_scaling, 0.0)
    if isinstance(scaling, Outcome):
        return scaling
    slack = _tolerance('goal_time_tolerance', goal.goal_time_tolerance, 0.5)
    tip_tolerance = _tolerance('goal_tip_tolerance', goal.goal_tip_tolerance, 1e-3)
    for value in (slack, tip_tolerance):
        if isinstance(value, Outcome):
            return value
    times = [seconds(wp.time_from_start) for wp in goal.waypoints]
    limit = node.core.bounds.max_duration
    if any(not math.isfinite(t) for t in times) or any(
            b <= a for a, b in zip([0.0] + times[:-1], times, strict=True)) or times[-1] > limit:
        shown = times if count <= 8 else times[:4] + ['...'] + times[-2:]
        return Outcome(False, ErrorCode.INVALID_INPUT, 'waypoint times must increase strictly '
                       'from 0 and end by %g s (max_duration), got %s' % (limit, shown))
    refused = node.core.refusal(now)
    if refused is not None:
        return refused
    return times, scaling, slack, tip_tolerance


async def follow_trajectory(node, goal_handle):
    """Execute one FollowTaskTrajectory goal; return its Result."""
    goal = goal_handle.request
    result = FollowTaskTrajectory.Result()

    def fail(code, message):
        goal_handle.abort()
        result.error_code, result.message = code, message
        return result
    checked = check_goal(node, goal, time.monotonic())
    if isinstance(checked, Outcome):
        return fail(checked.error_code, checked.message)
    times, scaling, slack, tip_tolerance = checked
    try:
        configurations = await _waypoint_configurations(node, goal.waypoints)
    except KinematicsError as exc:
        return fail(ErrorCode.UNREACHABLE if 'unreachable' in str(exc) else
                    ErrorCode.OUT_OF_LIMITS, 'trajectory refused: %s' % exc)
    refused = node.core.refusal(time.monotonic())   # the drives may have changed meanwhile
    if refused is not None:
        return fail(refused.error_code, refused.message)
    slots = np.diff([0.0] + times)
    try:
        needed = _segment_minimum_times(node, configurations, scaling)
    except KinematicsError as exc:
        return fail(ErrorCode.INVALID_INPUT, 'trajectory refused: %s' % exc)
    for k, (slot, need) in enumerate(zip(slots, needed, strict=True)):
        if need > slot + slack:
            return fail(ErrorCode.OUT_OF_LIMITS, 'waypoint %d needs %.3g s at the rack limits '
                        'but its slot is %.3g s' % (k, need, slot))
    node.end_stream()
    tier = node.state_tier
    feedback = FollowTaskTrajectory.Feedback()
    total = times[-1]
    clock = node.get_clock()        # stamps only; timing is on the steady clock, as the core's
    start = time.monotonic()
    for k, x in enumerate(configurations):
        outcome = node.core.move_to_configuration(x, scaling, max(slots[k], needed[k]),
                                                  time.monotonic())
        if not outcome.success:
            return fail(outcome.error_code, 'waypoint %d: %s' % (k, outcome.message))

        def tick(k=k, x=x):
            feedback.header.stamp = clock.now().to_msg()
            feedback.current_waypoint = k
            elapsed = time.monotonic() - start
            feedback.progress = float(min(1.0, elapsed / total))
            feedback.desired = configuration_msg(node.core.config if node.core.config is not None
                                                 else x)
            snapshot = node.latest_snapshot
            if snapshot is not None and node.core.config is not None:
                feedback.actual = configuration_msg(snapshot.x)
                planned = tier.tip_pose(node.geometry, node.core.config)[0]
                feedback.tip_error = float(np.linalg.norm(snapshot.tip_position - planned))
            goal_handle.publish_feedback(feedback)
            if goal_handle.is_cancel_requested:
                node.core.stop()

        finished = await _wait(node, lambda: node.core.mode != Mode.MOVING, tick,
                               max(slots[k], needed[k]) + slack + 1.0)
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
            result.error_code, result.message = ErrorCode.CANCELED, 'canceled at waypoint %d' % k
            return result
        if not finished or node.core.mode != Mode.HOLDING or node.core.abort_reason:
            node.core.stop()
            return fail(ErrorCode.TRACKING_ERROR if node.core.abort_reason else ErrorCode.TIMEOUT,
                        'waypoint %d: %s' % (k, node.core.abort_reason or node.core.message))
    # Settle: the servos lag the command a little. Measure the final tip error once every rack
    # is within SETTLE_COUNTS of the held command (or after SETTLE_MAX): a measurement from
    # before a stall of the drive's process would be of a rack still on its way.
    await _wait(node, lambda: False, lambda: None, SETTLE_MIN)
    await _wait(node, lambda: _settled(node), lambda: None, SETTLE_MAX)
    target_p, target_r = tier.tip_pose(node.geometry, configurations[-1])
    snapshot = node.latest_snapshot
    if snapshot is not None:
        result.final_tip_error = float(np.linalg.norm(snapshot.tip_position - target_p))
        cos = float(np.clip(snapshot.tip_rotation[:, 2] @ target_r[:, 2], -1, 1))
        result.final_direction_error = float(np.arccos(cos))
    if result.final_tip_error > tip_tolerance:
        return fail(ErrorCode.TRACKING_ERROR, 'final tip error %.3g m exceeds %.3g m'
                    % (result.final_tip_error, tip_tolerance))
    goal_handle.succeed()
    result.error_code, result.message = ErrorCode.SUCCESS, 'trajectory followed'
    return result
