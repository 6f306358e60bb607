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
