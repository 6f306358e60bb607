"""A worker process for the controller's slow computations, answered as rclpy Futures.

Inverse kinematics of an unreachable target tries every fallback start: 0.8 s on the exact_3d
tier, 18 s on the reference tier. Run in a service callback on the executor's thread, that
stops the command stream and trips the drives' watchdog; run on a thread of the same process,
it still starves the control loop through the GIL (measured: a 0.2 s gap in the stream). Here
it runs in one worker process (spawned at start-up, so the first request does not wait for its
imports); the callback awaits the Future and the executor keeps cycling meanwhile. At most
``max_pending`` jobs wait: a flood of requests is refused, not queued. Functions and arguments
must be picklable (module-level functions, the geometry, arrays).

The worker's lifetime is the controller's: it ignores SIGINT and SIGTERM (a Ctrl-C reaches the
whole process group; a worker that died of it broke the pool and printed tracebacks, while the
controller shuts it down itself), and it ends when the controller is gone, even by SIGKILL (it
would otherwise wait on its queue forever, an orphan).
"""

import concurrent.futures
import importlib
import multiprocessing
import os
import signal
import threading
import time

from rclpy.task import Future

PARENT_CHECK_PERIOD = 0.2   # [s] how often the worker looks whether the controller still runs
# The worker's niceness above the controller's. A goal's path check (tens of milliseconds of
# CPU) starts as the goal arrives; at the controller's own niceness, on a machine whose cores
# the loops share (two arms on two cores), it competed with the control loop for the core (gaps
# of several periods in the command stream, starting with the request). Niced, the loops'
# threads preempt it when they wake; on an idle core it runs as fast as before.
WORKER_NICENESS = 10


def _watch_parent(parent):
    while os.getppid() == parent:
        time.sleep(PARENT_CHECK_PERIOD)
    os._exit(0)   # reparented: the controller is gone, and nobody will read a result


def _worker_start(parent):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    os.nice(WORKER_NICENESS)      # raising one's own niceness needs no privilege
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name='parent_watch').start()


def _import(modules):
    for name in modules:
        importlib.import_module(name)
    return os.getpid()


class Offload:
    """Run functions in one worker process; results come back as rclpy Futures.

    ``preload``: modules the worker imports at start-up, so that the first request does not
    wait for them (the controller's solvers: 0.6 s for the first tip goal otherwise).
    ``on_done``: called (from the pool's thread) once a result is in its Future: an executor
    that waits on its entities, not on such Futures, is woken by it (a guard condition's
    ``trigger``) to resume the callback that awaits the result.
    """

    def __init__(self, max_pending=4, preload=(), on_done=None):
        self.max_pending = max_pending
        self._on_done = on_done
        self._preload = tuple(preload)
        self._preparations = []
        self._lock = threading.Lock()
        self._pending = 0
        self._pool = None
        self._start()

    def _start(self):
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=1, mp_context=multiprocessing.get_context('spawn'),
            initializer=_worker_start, initargs=(os.getpid(),))
        # Spawn the worker and import its modules now, not at the first request.
        self._pool.submit(_import, self._preload)
        for fn, args in self._preparations:   # a restarted worker prepares again
            self._pool.submit(fn, *args)

    def prepare(self, fn, *args):
        """Run ``fn(*args)`` in the worker now, ahead of the requests it makes faster.

        No result and no place in ``max_pending``; a worker started after a crash runs it
        again. For caches of the worker process (the IK's table of cold starts).
        """
        if (fn, args) not in self._preparations:
            self._preparations.append((fn, args))
        try:
            self._pool.submit(fn, *args)
        except concurrent.futures.process.BrokenProcessPool:
            self._start()

    def submit(self, fn, *args):
        """An rclpy Future of ``fn(*args)``, or None when ``max_pending`` jobs already wait."""
        with self._lock:
            if self._pending >= self.max_pending:
                return None
            self._pending += 1
        future = Future()

        def done(job):
            with self._lock:
                self._pending -= 1
            try:
                future.set_result(job.result())
            except concurrent.futures.process.BrokenProcessPool as exc:
                self._start()            # the worker died (killed?): a new one for the next
                future.set_exception(exc)
            except Exception as exc:  # noqa: BLE001 - handed to the awaiting callback
                future.set_exception(exc)
            if self._on_done is not None:
                self._on_done()
        try:
            self._pool.submit(fn, *args).add_done_callback(done)
        except concurrent.futures.process.BrokenProcessPool:
            self._start()
            self._pool.submit(fn, *args).add_done_callback(done)
        return future

    def close(self):
        """Stop the worker; jobs not started are dropped."""
        self._pool.shutdown(wait=False, cancel_futures=True)
