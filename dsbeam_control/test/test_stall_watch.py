"""The stall check's reading of faulthandler's dumps (``benchmarks/stall_watch.py``).

``startup_stall_check.py`` names where a node's loop threads were blocked from the dumps that
faulthandler writes; here a real dump, written while one deadline loop is inside its cycle and
another waits for its deadline, is read back.
"""

import faulthandler
import re
import threading

from dsbeam_control.controller.loop import DeadlineLoop
from script_helpers import load_script


def stall_watch():
    return load_script('stall_watch')


def _dump_inside_a_cycle(path, block):
    """A dump of this process written while one loop's cycle runs ``block``; its text."""
    done = threading.Event()
    with open(path, 'w') as out:
        def cycle():
            if not done.is_set():
                # Half a second on: the idle loop, started just before, has long been in
                # its deadline wait by then, even on a loaded machine.
                faulthandler.dump_traceback_later(0.5, repeat=False, file=out)
                block()
                done.set()
        busy = DeadlineLoop(0.01, cycle, name='busy').start()
        idle = DeadlineLoop(10.0, lambda: None, name='idle').start()
        try:
            assert done.wait(10.0), 'the cycle did not run'
        finally:
            faulthandler.cancel_dump_traceback_later()
            busy.stop()
            idle.stop()
    with open(path) as stream:
        return stream.read()


def _wait_two_seconds():
    # Far longer than the dump's 0.5 s: a loaded machine still dumps while it waits.
    threading.Event().wait(2.0)


def test_the_blocked_loop_thread_is_named_and_the_waiting_one_left_out(tmp_path):
    text = _dump_inside_a_cycle(tmp_path / 'dump.txt', _wait_two_seconds)
    frames = stall_watch().loop_frames(text)
    assert len(frames) == 1 and len(frames[0]) == 1, frames      # one dump, one busy loop
    # Blocked outside this project's code: the call, and where in this code it was made.
    assert re.fullmatch(r'.*threading\.py:\d+ in wait, called from '
                        r'test/test_stall_watch\.py:\d+ in _wait_two_seconds',
                        frames[0][0]), frames


def test_a_text_without_dumps_names_nothing():
    assert stall_watch().loop_frames('') == []
    assert stall_watch().loop_frames('no dump here\n') == []
