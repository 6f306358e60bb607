"""Timed trajectories for the controller core (no ROS): waypoint times and segment timing.

A trajectory is K waypoint configurations with times from its start. Each segment runs rest to
rest from the previous waypoint's racks (the first from the present command) and lasts its time
slot, or longer when the rack limits need it. The shortest time is planned exactly as the core
plans a goal (Ruckig at ``ControllerCore.planning_limits`` of the speed scaling), so a
trajectory that passes here is not refused mid-way by a segment's own plan.
"""

import math

import numpy as np
import ruckig

from ..error_codes import ErrorCode
from ..kinematics import rack_lengths_exact
from .core import Outcome


def check_waypoint_times(times, max_duration):
    """None when ``times`` [s] increase strictly from 0 and end by ``max_duration``; else why."""
    if any(not math.isfinite(t) for t in times) or any(
            b <= a for a, b in zip([0.0] + list(times[:-1]), times, strict=True)) or (
            times[-1] > max_duration):
        shown = list(times) if len(times) <= 8 else list(times[:4]) + ['...'] + list(times[-2:])
        return Outcome(False, ErrorCode.INVALID_INPUT, 'waypoint times must increase strictly '
                       'from 0 and end by %g s (max_duration), got %s' % (max_duration, shown))
    return None


def segment_minimum_times(core, configurations, scaling):
    """Shortest rest-to-rest time [s] of each segment at the core's planning limits.

    Returns the list, or the refusing Outcome when Ruckig finds no trajectory.
    """
    velocity, acceleration, jerk = core.planning_limits(scaling)
    otg = ruckig.Ruckig(6)
    inp = ruckig.InputParameter(6)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (
        [velocity] * 6, [acceleration] * 6, [jerk] * 6)
    trajectory = ruckig.Trajectory(6)
    times = []
    start = core.command_position
    for x in configurations:
        target = rack_lengths_exact(core.geometry, x)
        inp.current_position, inp.target_position = start.tolist(), target.tolist()
        try:
            result = otg.calculate(inp, trajectory)
        except (ValueError, RuntimeError):
            result = ruckig.Result.Error
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            return Outcome(False, ErrorCode.INVALID_INPUT, 'trajectory refused: no rack '
                           'trajectory to waypoint %d (Ruckig)' % len(times))
        times.append(trajectory.duration)
        start = target
    return times


def segment_durations(core, configurations, times, scaling, slack):
    """Duration [s] of each segment, or the Outcome refusing the trajectory.

    Parameters
    ----------
    core : ControllerCore
    configurations : sequence of ndarray (5,)
        The waypoints, already validated.
    times : sequence of float
        Waypoint times from the start [s] (see :func:`check_waypoint_times`).
    scaling : float
        Speed scaling of the rack limits (validated by ``ControllerCore.check_timing``).
    slack : float
        How far [s] a segment may run over its slot before the trajectory is refused.
    """
    needed = segment_minimum_times(core, configurations, scaling)
    if isinstance(needed, Outcome):
        return needed
    slots = np.diff([0.0] + list(times))
    for k, (slot, need) in enumerate(zip(slots, needed, strict=True)):
        if need > slot + slack:
            return Outcome(False, ErrorCode.OUT_OF_LIMITS, 'waypoint %d needs %.3g s at the rack '
                           'limits but its slot is %.3g s' % (k, need, slot))
    return [max(slot, need) for slot, need in zip(slots, needed, strict=True)]
