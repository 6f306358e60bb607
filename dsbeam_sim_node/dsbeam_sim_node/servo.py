"""Servo model of the six rack drives: what the simulator's racks do with a command.

Per rack, each step of ``dt``: the set-point (command position plus velocity feed-forward times
the lag) is tracked by a first-order lag of time constant ``lag`` [s], limited to the rack
velocity and acceleration limits and to the speed that can still brake to the set-point; an
optional backlash dead band sits between motor and rack; the reported position is quantised to
the encoder step and may carry seeded Gaussian noise.
All arrays are preallocated: ``step`` allocates nothing per call beyond numpy temporaries.
"""

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class ServoParameters:
    """Parameters of the servo model (SI units)."""

    max_velocity: float            # [m/s]
    max_acceleration: float        # [m/s^2]
    lag: float = 0.01              # first-order time constant [s]; 0 = ideal tracking
    encoder_step: float = 0.0      # quantisation of the reported position [m]; 0 = none
    backlash: float = 0.0          # total dead band between motor and rack [m]
    noise: float = 0.0             # standard deviation of the reported position [m]
    seed: int = 0

    def __post_init__(self):
        for name in ('max_velocity', 'max_acceleration'):
            if not getattr(self, name) > 0:
                raise ValueError('servo %s must be > 0, got %r' % (name, getattr(self, name)))
        for name in ('lag', 'encoder_step', 'backlash', 'noise'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError('servo %s must be >= 0, got %r' % (name, value))


# [s] A tick this long after the previous one is a stall of the process, not jitter (the
# controller's LATE_CYCLE): only then are the commands that came meanwhile still queued behind
# it, so only then does the tick judge no watchdog.
STALL = 0.1


class RealTimeSteps:
    """How many servo steps of ``dt`` each tick of the simulator takes, so drives keep real time.

    On time, one. A tick that comes ``n`` periods late takes one step and owes the other
    ``n - 1`` to the next tick: the late tick still holds the command from before the delay
    (the executor takes the commands that queued up only after it), the next one has the newest
    and pays the debt towards it, so that the racks move in the missed time as far as their
    limits let them, as real drives would have. At most ``max_owed`` steps are owed (their cost
    is bounded); time beyond that is lost, and the racks then lag the wall clock by it.
    """

    def __init__(self, dt, max_owed):
        self.dt, self.max_owed = dt, int(max_owed)
        self._last = None
        self._owed = 0
        self._gap = 0.0

    def steps(self, now):
        """The steps to take at time ``now`` [s] (monotonic)."""
        self._gap = 0.0 if self._last is None else now - self._last
        late = 1 if self._last is None else max(1, int(round(self._gap / self.dt)))
        self._last = now
        steps = 1 + self._owed
        self._owed = min(late - 1, self.max_owed)
        return steps

    @property
    def late(self):
        """Whether the last tick came late (it owes steps to the next)."""
        return self._owed > 0

    @property
    def stalled(self):
        """Whether the last tick came more than ``STALL`` after the one before."""
        return self._gap > STALL


class ServoBank:
    """Six rack servos stepped together."""

    def __init__(self, params, initial_positions):
        self.params = params
        self.motor = np.array(initial_positions, dtype=float)   # motor-side position [m]
        self.rack = self.motor.copy()                            # rack-side position [m]
        self.velocity = np.zeros_like(self.motor)
        self.target = self.motor.copy()
        self.feed_forward = np.zeros_like(self.motor)
        self._rng = np.random.default_rng(params.seed)

    def command(self, positions, velocities=None):
        """Set new targets (validated by the caller)."""
        self.target[:] = positions
        self.feed_forward[:] = 0.0 if velocities is None else velocities

    def hold(self):
        """Hold the current rack positions (stop, watchdog, disable)."""
        self.target[:] = self.motor
        self.feed_forward[:] = 0.0

    def step(self, dt):
        """Advance the model by ``dt`` seconds."""
        p = self.params
        # Track the moving set-point: its velocity (feed-forward) plus a correction of the error
        # over the lag; the correction never asks for more than can still brake to the set-point
        # (no overshoot).
        setpoint = self.target + self.feed_forward * p.lag
        error = setpoint - self.motor
        correction = error / max(p.lag, dt)
        # Discrete form: braking by a dt per step from v covers v dt + (v - a dt) dt + ...
        step_dv = p.max_acceleration * dt
        brake = np.sqrt(2 * p.max_acceleration * np.abs(error) + step_dv ** 2 / 4) - step_dv / 2
        # np.minimum/np.maximum rather than np.clip: a third of the cost on six values, and
        # this runs every servo step.
        wanted = self.feed_forward + np.minimum(np.maximum(correction, -brake), brake)
        wanted = np.minimum(np.maximum(wanted, -p.max_velocity), p.max_velocity)
        dv = np.minimum(np.maximum(wanted - self.velocity, -step_dv), step_dv)
        self.velocity += dv
        self.motor += self.velocity * dt
        if p.backlash > 0:
            half = p.backlash / 2
            self.rack = np.clip(self.rack, self.motor - half, self.motor + half)
        else:
            self.rack[:] = self.motor

    def measured(self):
        """Return the reported rack positions (6,) [m]: noise, then encoder quantisation."""
        p = self.params
        out = self.rack.copy()
        if p.noise > 0:
            out += self._rng.normal(0.0, p.noise, out.shape)
        if p.encoder_step > 0:
            out = np.round(out / p.encoder_step) * p.encoder_step
        return out
