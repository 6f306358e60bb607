"""Where a node's threads were while none of its Python could run: faulthandler's dumps.

Loaded into a node's process before its ``main`` (``startup_stall_check.py`` does that): a
thread re-arms faulthandler's watchdog every ``every`` seconds with a ``timeout``. When that
thread itself cannot run for ``timeout`` (a thread holds the interpreter lock while blocked in
C, or the whole process is stopped), the watchdog, a C thread that needs no lock, writes the
Python stack of every thread to the file: the blocked thread's innermost frame is the call it
is blocked in. Costs one wake-up of the re-arming thread per ``every``.
"""

import faulthandler
import threading
import time

DUMP_HEADER = 'Timeout ('       # how faulthandler starts each dump


def install(path, timeout=0.15, every=0.02):
    """Start the re-arming thread; dumps go to ``path``."""
    out = open(path, 'w', buffering=1)

    def rearm():
        while True:
            faulthandler.dump_traceback_later(timeout, repeat=False, file=out)
            time.sleep(every)
    threading.Thread(target=rearm, name='stall_watch', daemon=True).start()


def loop_frames(text):
    """Per dump in ``text``, the innermost frame of each loop thread that was not waiting.

    A loop thread is one running ``DeadlineLoop._run`` (``controller/loop.py``); waiting is
    its deadline wait (``StopSignal.wait``). Returns a list (one entry per dump) of lists of
    'file:line in function' strings, the file relative to its package folder.
    """
    dumps = []
    for dump in text.split(DUMP_HEADER)[1:]:
        found = []
        for thread in dump.split('\nThread ')[1:]:
            frames = [line.strip() for line in thread.splitlines()[1:]
                      if line.strip().startswith('File ')]
            if not any('loop.py' in f and f.endswith(' in _run') for f in frames):
                continue
            innermost = frames[0]
            if 'loop.py' in innermost and innermost.endswith(' in wait'):
                continue
            ours = next((f for f in frames if 'dsbeam' in f), innermost)
            found.append(_short(innermost) + ('' if ours is innermost else
                                              ', called from ' + _short(ours)))
        dumps.append(found)
    return dumps


def _short(frame):
    """A faulthandler frame as 'rclpy/publisher.py:72 in publish' (two folders of the path)."""
    path, _, rest = frame[len('File "'):].partition('", line ')
    parts = path.split('/')
    for anchor in ('site-packages', 'dsbeam_control', 'dsbeam_sim_node'):
        if anchor in parts:
            parts = parts[len(parts) - parts[::-1].index(anchor):]
            break
    line, _, function = rest.partition(' in ')
    return '%s:%s in %s' % ('/'.join(parts[-2:]), line, function)
