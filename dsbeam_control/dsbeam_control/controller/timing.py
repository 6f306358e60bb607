"""Cycle statistics of a fixed-rate loop: achieved rate, period jitter, overruns, CPU per cycle.

Preallocated ring buffers: recording a cycle allocates nothing.
"""

import numpy as np


class CycleStats:
    """Periods and busy times of the last ``capacity`` cycles."""

    def __init__(self, nominal_period, capacity=20000):
        self.nominal = nominal_period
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

    def summary(self):
        """Dict: achieved rate [Hz], period p50/p99/max [s], overruns, busy mean [s]."""
        n = min(self.count, len(self.periods))
        if n == 0:
            return {'achieved_rate_hz': 0.0, 'period_p50_s': 0.0, 'period_p99_s': 0.0,
                    'period_max_s': 0.0, 'overruns': 0, 'busy_mean_s': 0.0}
        periods = self.periods[:n]
        return {'achieved_rate_hz': 1.0 / periods.mean(),
                'period_p50_s': float(np.percentile(periods, 50)),
                'period_p99_s': float(np.percentile(periods, 99)),
                'period_max_s': float(periods.max()),
                'overruns': int(np.sum(periods > 1.5 * self.nominal)),
                'busy_mean_s': float(self.busy[:n].mean())}
