"""Where a node's CPU time goes: thread CPU time around named functions, read on a signal.

Loaded into a node's process before its ``main`` (``cpu_benchmark.py`` does that): every
function named in ``install`` is wrapped, and each call adds its thread CPU time to that
function, inclusive and without the named functions it called (its own time). SIGUSR1 appends
one JSON line with the totals so far, the process's CPU time and the monotonic clock to the
output file; two lines apart give one phase. Functions that do not exist in the code being
measured are skipped (the baseline has other ones). The wrappers cost a little themselves
(two clock reads per call), which the own-time figures include.
"""

import functools
import importlib
import json
import signal
import threading
import time


class _Totals:
    def __init__(self):
        self.lock = threading.Lock()
        self.by_name = {}          # name -> [inclusive s, own s, calls]
        self.local = threading.local()

    def wrap(self, name, fn):
        row = self.by_name.setdefault(name, [0.0, 0.0, 0])
        local, lock, clock = self.local, self.lock, time.thread_time

        @functools.wraps(fn)
        def measured(*args, **kwargs):
            stack = getattr(local, 'stack', None)
            if stack is None:
                stack = local.stack = []
            stack.append(0.0)
            start = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                spent = clock() - start
                inner = stack.pop()
                if stack:
                    stack[-1] += spent
                with lock:
                    row[0] += spent
                    row[1] += spent - inner
                    row[2] += 1
        return measured

    def snapshot(self):
        with self.lock:
            rows = {name: list(row) for name, row in self.by_name.items()}
        return {'functions': rows, 'process_cpu_s': time.process_time(),
                'monotonic_s': time.monotonic()}


def _resolve(target):
    """(owner, attribute) of 'module:Class.method' or 'module:function'."""
    module_name, _, path = target.partition(':')
    owner = importlib.import_module(module_name)
    *outer, attribute = path.split('.')
    for part in outer:
        owner = getattr(owner, part)
    return owner, attribute


def install(targets, output):
    """Wrap every existing function of ``targets``; SIGUSR1 appends the totals to ``output``."""
    totals = _Totals()
    for target in targets:
        try:
            owner, attribute = _resolve(target)
            fn = getattr(owner, attribute)      # a class's own or inherited plain method
        except (ImportError, AttributeError):
            continue          # not in this version of the code
        setattr(owner, attribute, totals.wrap(target, fn))

    def dump(signum, frame):
        with open(output, 'a') as stream:
            stream.write(json.dumps(totals.snapshot()) + '\n')
    signal.signal(signal.SIGUSR1, dump)
