"""The follow_trajectory action: task-space waypoints with times, one segment after another.

Every waypoint is checked before motion (finite, inside the limits, reachable through inverse
kinematics, times strictly increasing, each segment feasible within its time slot at the rack
limits); then each segment is a timed move (Ruckig with a minimum duration) from the state the
previous one left, with feedback while it runs.
"""

import math
import time

import numpy as np
from rclpy.task import Future

from dsbeam_msgs.action import FollowTaskTrajectory
from dsbeam_msgs.msg import ErrorCode, TaskGoal

from ..error_codes import code_for
from ..kinematics import KinematicsError
from ..kinematics.configuration import check_configuration
from ..ros_msgs import configuration_msg, seconds
from ..spinning import AwakeDeadline
from .core import Mode, Outcome
from .trajectory import check_waypoint_times, segment_durations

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
    """Configurations of the waypoints (IK chained from the current one), or the refusal.

    Inverse kinematics runs in the controller's worker process (``goal_configuration``, the
    node's one dispatch on the goal type); every waypoint's limits are checked here, handing
    the thread back to the control loop every ``_CHECK_SLICE``.
    """
    seed = node.core.config
    out = []
    slice_start = time.monotonic()
    for k, wp in enumerate(waypoints):
        if time.monotonic() - slice_start > _CHECK_SLICE:
            await _pause(node)
            slice_start = time.monotonic()
        x = await node.goal_configuration(wp.goal, seed)
        if wp.goal.type == TaskGoal.TYPE_TIP_TARGET:
            slice_start = time.monotonic()    # the solve ran on the worker meanwhile
        if not isinstance(x, Outcome):
            try:
                check_configuration(node.geometry, x)
            except KinematicsError as exc:
                x = Outcome(False, code_for(exc), str(exc))
        if isinstance(x, Outcome):
            return Outcome(False, x.error_code, 'trajectory refused: waypoint %d: %s'
                           % (k, x.message))
        out.append(x)
        seed = x
    return out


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
    refused = check_waypoint_times(times, node.core.bounds.max_duration) or node.core.refusal(now)
    if refused is not None:
        return refused
    return times, scaling, slack, tip_tolerance


async def _plan(node, goal):
    """The trajectory's configurations and segment durations, or the refusing Outcome."""
    checked = check_goal(node, goal, time.monotonic())
    if isinstance(checked, Outcome):
        return checked
    times, scaling, slack, tip_tolerance = checked
    configurations = await _waypoint_configurations(node, goal.waypoints)
    if isinstance(configurations, Outcome):
        return configurations
    refused = node.core.refusal(time.monotonic())   # the drives may have changed meanwhile
    if refused is not None:
        return refused
    durations = segment_durations(node.core, configurations, times, scaling, slack)
    if isinstance(durations, Outcome):
        return durations
    return configurations, durations, times[-1], scaling, slack, tip_tolerance


def _feedback_tick(node, goal_handle, feedback, k, x, start, total, tier):
    """Publish the feedback of segment k; a cancel request stops the motion."""
    core = node.core
    feedback.header.stamp = node.get_clock().now().to_msg()   # stamps only (steady timing)
    feedback.current_waypoint = k
    feedback.progress = float(min(1.0, (time.monotonic() - start) / total))
    feedback.desired = configuration_msg(core.config if core.config is not None else x)
    snapshot = node.latest_snapshot
    if snapshot is not None and core.config is not None:
        feedback.actual = configuration_msg(snapshot.x)
        planned = tier.tip_pose(node.geometry, core.config)[0]
        feedback.tip_error = float(np.linalg.norm(snapshot.tip_position - planned))
    goal_handle.publish_feedback(feedback)
    if goal_handle.is_cancel_requested:
        core.stop()


async def _final_errors(node, tier, target, result):
    """Fill the result's final tip and direction errors once the racks have settled."""
    # Settle: the servos lag the command a little. Measure the final tip error once every rack
    # is within SETTLE_COUNTS of the held command (or after SETTLE_MAX): a measurement from
    # before a stall of the drive's process would be of a rack still on its way.
    await _wait(node, lambda: False, lambda: None, SETTLE_MIN)
    await _wait(node, lambda: _settled(node), lambda: None, SETTLE_MAX)
    target_p, target_r = tier.tip_pose(node.geometry, target)
    snapshot = node.latest_snapshot
    if snapshot is not None:
        result.final_tip_error = float(np.linalg.norm(snapshot.tip_position - target_p))
        cos = float(np.clip(snapshot.tip_rotation[:, 2] @ target_r[:, 2], -1, 1))
        result.final_direction_error = float(np.arccos(cos))


async def follow_trajectory(node, goal_handle):
    """Execute one FollowTaskTrajectory goal; return its Result.

    Planning (checks, inverse kinematics, segment timing) is :func:`_plan` and the core's
    :mod:`.trajectory`; here: the segments one after another, feedback, cancel and the result.
    """
    result = FollowTaskTrajectory.Result()

    def fail(code, message):
        goal_handle.abort()
        result.error_code, result.message = code, message
        return result
    plan = await _plan(node, goal_handle.request)
    if isinstance(plan, Outcome):
        return fail(plan.error_code, plan.message)
    configurations, durations, total, scaling, slack, tip_tolerance = plan
    node.end_stream()
    tier = node.state_tier
    feedback = FollowTaskTrajectory.Feedback()
    start = time.monotonic()
    for k, (x, duration) in enumerate(zip(configurations, durations, strict=True)):
        outcome = node.core.move_to_configuration(x, scaling, duration, time.monotonic())
        if not outcome.success:
            return fail(outcome.error_code, 'waypoint %d: %s' % (k, outcome.message))
        finished = await _wait(node, lambda: node.core.mode != Mode.MOVING, lambda k=k, x=x: (
            _feedback_tick(node, goal_handle, feedback, k, x, start, total, tier)),
            duration + slack + 1.0)
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
            result.error_code, result.message = ErrorCode.CANCELED, 'canceled at waypoint %d' % k
            return result
        if not finished or node.core.mode != Mode.HOLDING or node.core.abort_reason:
            node.core.stop()
            return fail(ErrorCode.TRACKING_ERROR if node.core.abort_reason else ErrorCode.TIMEOUT,
                        'waypoint %d: %s' % (k, node.core.abort_reason or node.core.message))
    await _final_errors(node, tier, configurations[-1], result)
    if result.final_tip_error > tip_tolerance:
        return fail(ErrorCode.TRACKING_ERROR, 'final tip error %.3g m exceeds %.3g m'
                    % (result.final_tip_error, tip_tolerance))
    goal_handle.succeed()
    result.error_code, result.message = ErrorCode.SUCCESS, 'trajectory followed'
    return result
