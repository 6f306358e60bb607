"""A request sent as several copies: which answer counts (the CLI's and the tests' resend)."""

from types import SimpleNamespace

from dsbeam_control.error_codes import ErrorCode
from dsbeam_control.spinning import final_answer
from rclpy.task import Future


def _future(answer=None):
    future = Future()
    if answer is not None:
        future.set_result(answer)
    return future


def test_the_first_answer_wins_unless_its_own_resend_preempted_it():
    ok = SimpleNamespace(success=True, error_code=ErrorCode.SUCCESS)
    preempted = SimpleNamespace(success=False, error_code=ErrorCode.PREEMPTED)
    assert final_answer([_future()]) is None
    assert final_answer([_future(ok), _future()]) is ok
    # The first copy was replaced by the second: wait for the second, then take it.
    assert final_answer([_future(preempted), _future()]) is None
    assert final_answer([_future(preempted), _future(ok)]) is ok
    # A goal preempted by someone else's newer goal (no later copy of ours) is the answer.
    assert final_answer([_future(preempted)]) is preempted
    assert final_answer([_future(), _future(ok)]) is ok         # whichever copy came first
    assert final_answer([_future(SimpleNamespace(success=True))]).success   # no error code
