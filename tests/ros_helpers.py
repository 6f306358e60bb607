"""Helpers of the cross-package tests: spinning with a deadline, child processes by id."""

import os
import signal
import subprocess
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def spin_until(executor, predicate, timeout, step=0.02, on_wait=None):
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` seconds pass; return it."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        if on_wait is not None:
            on_wait()
        executor.spin_once(timeout_sec=step)
    return True


class ChildProcess:
    """A helper process of the test, started in its own session and stopped by its own id."""

    def __init__(self, argv, env=None):
        self.proc = subprocess.Popen(
            argv, env=env or os.environ.copy(), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, start_new_session=True)

    def stop(self, timeout=10.0):
        """Send SIGINT, wait, then SIGKILL; return the process output."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=timeout)
        return self.proc.stdout.read() if self.proc.stdout else ''
