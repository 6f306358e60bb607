"""Cycle statistics of a fixed-rate loop: achieved rate, period jitter, overruns, CPU per cycle.

Preallocated ring buffers: recording a cycle allocates nothing.
"""

import numpy as np

STALL = 5e-3      # [s] a period longer than this counts as a stall of the loop
WINDOW = 60.0     # [s] of cycles the statistics cover, at the nominal rate


class CycleStats:
    """Periods and busy times of the last ``capacity`` cycles (default: WINDOW seconds)."""

    def __init__(self, nominal_period, capacity=None):
        self.nominal = nominal_period
        if capacity is None:
            capacity = int(round(WINDOW / nominal_period))
        self.periods = np.zeros(capacity)
        self.busy = np.zeros(capacity)
        self.count = 0
        self._last = None
        self._start = None

    def tick(self, now):
        """Mark the start of a cycle at ``now`` [s]."""
        if self._last is not None:
            self.periods[self.count % len(self.periods)] = now - self._last
            self.count += 1
        self._last = self._start = now

    def work_done(self, now):
        """Mark the end of the cycle's work."""
        if self._start is not None and self.count:
            self.busy[(self.count - 1) % len(self.busy)] = now - self._start

    def recent_rate(self, seconds=1.0):
        """The achieved rate [Hz] over the last ``seconds`` of cycles (0 before two cycles)."""
        n = min(self.count, len(self.periods), max(1, int(round(seconds / self.nominal))))
        if n == 0:
            return 0.0
        end = self.count % len(self.periods)
        if end >= n:
            total = float(self.periods[end - n:end].sum())
        else:   # the window wraps around the ring
            total = float(self.periods[:end].sum() + self.periods[end - n:].sum())
        return n / total if total > 0 else 0.0

    def summary(self):
        """Dict: achieved rate [Hz], period p50/p99/max [s], overruns, stalls, busy mean [s].

        Overruns are periods over 1.5 nominal, stalls periods over STALL.
        """
        n = min(self.count, len(self.periods))
        if n == 0:
            return {'achieved_rate_hz': 0.0, 'period_p50_s': 0.0, 'period_p99_s': 0.0,
                    'period_max_s': 0.0, 'overruns': 0, 'stalls': 0, 'busy_mean_s': 0.0}
        periods = self.periods[:n]
        return {'achieved_rate_hz': 1.0 / periods.mean(),
                'period_p50_s': float(np.percentile(periods, 50)),
                'period_p99_s': float(np.percentile(periods, 99)),
                'period_max_s': float(periods.max()),
                'overruns': int(np.sum(periods > 1.5 * self.nominal)),
                'stalls': int(np.sum(periods > STALL)),
                'busy_mean_s': float(self.busy[:n].mean())}


SLOW_LOOP = 0.8   # diagnostics warn while the loop runs below this fraction of its rate


def slow_loop_warning(recent_rate, configured_rate):
    """Why motions run slower than planned, while the loop is below SLOW_LOOP of its rate; ''.

    A cycle advances the trajectory by the time since the previous one, up to a few periods
    (core.MAX_ADVANCE_PERIODS), so on a machine that cannot give the loop its rate a motion
    slows instead of jumping ahead of the drives.
    """
    if recent_rate <= 0.0 or recent_rate >= SLOW_LOOP * configured_rate:
        return ''
    return ('the control loop runs at %.0f Hz of its %.0f Hz (%.0f %%): late cycles slow the '
            'motions (a loaded machine?)' % (recent_rate, configured_rate,
                                             100.0 * recent_rate / configured_rate))
