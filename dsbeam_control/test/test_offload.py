"""The controller's worker process: answers, refusals, a dead worker, and its lifetime."""

import os
import select
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from dsbeam_control.controller.offload import Offload

PARENT = textwrap.dedent('''
    import os, signal, sys, time
    from dsbeam_control.controller.offload import Offload

    def main():
        stop = []
        signal.signal(signal.SIGINT, lambda *_: stop.append(1))
        offload = Offload()
        future = offload.submit(os.getpid)
        deadline = time.monotonic() + 60
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        print(future.result(), flush=True)
        while not stop and time.monotonic() < deadline:
            time.sleep(0.05)
        offload.close()

    if __name__ == '__main__':
        main()
''')


def _wait(future, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not future.done():
        assert time.monotonic() < deadline, 'no answer from the worker within %g s' % timeout
        time.sleep(0.01)
    return future


def _gone(pid):
    """Whether ``pid`` no longer runs (a zombie that nobody reaps counts as gone)."""
    try:
        with open('/proc/%d/stat' % pid) as f:
            return f.read().rsplit(')', 1)[1].split()[0] in ('Z', 'X')
    except FileNotFoundError:
        return True


def _wait_gone(pid, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not _gone(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.fixture
def offload():
    o = Offload(max_pending=2)
    yield o
    o.close()


def test_answers_and_refuses_beyond_max_pending(offload):
    assert _wait(offload.submit(pow, 3, 4)).result() == 81
    slow = [offload.submit(time.sleep, 1.0) for _ in range(2)]
    assert all(f is not None for f in slow)
    assert offload.submit(pow, 2, 2) is None          # two already wait: refused, not queued
    for f in slow:
        _wait(f)
    assert _wait(offload.submit(pow, 2, 3)).result() == 8   # room again


def test_the_worker_runs_niced_below_the_controller(offload):
    # Its path checks must yield to the loops when they wake (offload.WORKER_NICENESS).
    from dsbeam_control.controller.offload import WORKER_NICENESS
    pid = _wait(offload.submit(os.getpid)).result()
    assert pid != os.getpid()
    assert os.getpriority(os.PRIO_PROCESS, pid) == min(
        19, os.getpriority(os.PRIO_PROCESS, 0) + WORKER_NICENESS)


def test_an_exception_reaches_the_awaiting_side(offload):
    future = _wait(offload.submit(int, 'not a number'))
    with pytest.raises(ValueError):
        future.result()


def _kill_the_worker_mid_job(offload):
    """SIGKILL the worker while it runs a job: that job fails, a new worker takes the next."""
    worker = _wait(offload.submit(os.getpid)).result()
    job = offload.submit(time.sleep, 30.0)
    time.sleep(0.5)
    os.kill(worker, signal.SIGKILL)
    with pytest.raises(Exception, match='terminated abruptly|broken'):
        _wait(job).result()
    assert _wait(offload.submit(os.getpid)).result() != worker


def test_a_killed_worker_fails_its_job_and_a_new_one_takes_the_next(offload):
    _kill_the_worker_mid_job(offload)


def _parent(tmp_path):
    script = tmp_path / 'parent.py'
    script.write_text(PARENT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    ready, _, _ = select.select([proc.stdout], [], [], 90.0)    # the parent waits 60 s at most
    assert ready, 'the parent printed no worker id'
    worker = int(proc.stdout.readline())
    return proc, worker


def _end(proc, worker):
    """Kill what the test started and is still running, by its own ids."""
    for pid in (proc.pid, worker):
        if not _gone(pid):
            os.kill(pid, signal.SIGKILL)
    proc.wait(timeout=20)


def test_the_worker_ends_when_the_controller_is_killed(tmp_path):
    proc, worker = _parent(tmp_path)
    try:
        os.kill(proc.pid, signal.SIGKILL)             # by its own id: the worker is orphaned
        proc.wait(timeout=20)
        assert _wait_gone(worker), 'the worker outlived its controller'
    finally:
        _end(proc, worker)


def test_ctrl_c_to_the_process_group_leaves_the_worker_to_the_controller(tmp_path):
    proc, worker = _parent(tmp_path)
    try:
        os.killpg(proc.pid, signal.SIGINT)            # what a terminal's Ctrl-C does
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0 and 'Traceback' not in err, err
        assert _wait_gone(worker)
    finally:
        _end(proc, worker)


def _imported(name):
    return name in sys.modules


def test_preloaded_modules_are_imported_at_start_up_and_a_bad_one_breaks_nothing():
    o = Offload(preload=('dsbeam_control.controller.core', 'no_such_module_here'))
    try:
        future = o.submit(_imported, 'dsbeam_control.controller.core')
        _wait(future)
        assert future.result() is True          # before any request needed it
        future = o.submit(os.getpid)
        _wait(future)
        assert future.result() != os.getpid()
    finally:
        o.close()


def _start_tables_built():
    from dsbeam_control.kinematics.ik import start_table
    return start_table.cache_info().currsize


def test_preparations_run_ahead_of_requests_and_again_in_a_restarted_worker():
    from dsbeam_control.controller.core import prepare_tip_goals
    from dsbeam_control.kinematics import ArmGeometry
    o = Offload()
    try:
        o.prepare(prepare_tip_goals, ArmGeometry.default(), 'planar')
        o.prepare(prepare_tip_goals, ArmGeometry.default(), 'planar')   # kept once
        future = _wait(o.submit(_start_tables_built))
        assert future.result() == 1             # built before this request ran
        _kill_the_worker_mid_job(o)
        future = _wait(o.submit(_start_tables_built))
        assert future.result() == 1             # the new worker prepared the table again
    finally:
        o.close()


def test_every_answer_calls_on_done_after_its_future_holds_it():
    # The controller's executor waits on its entities, not on these Futures: on_done (a guard
    # condition's trigger there) must follow every answer and error, with the Future done.
    seen = []
    offload = Offload(on_done=lambda: seen.append(future.done() if future else None))
    try:
        future = None
        future = offload.submit(os.getpid)
        _wait(future)
        deadline = time.monotonic() + 60.0
        while len(seen) < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        failing = offload.submit(int, 'not a number')
        future = failing
        _wait(failing)
        while len(seen) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen == [True, True]
        assert isinstance(failing.exception(), ValueError)
    finally:
        offload.close()
