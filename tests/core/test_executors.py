import os
import signal

from pcframework.train.executors import LocalExecutor


def _square(payload):
    return {"status": "ok", "value": payload["x"] ** 2}


def _die(payload):
    if payload["x"] == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    if payload["x"] == 2:
        raise RuntimeError("boom")
    return {"status": "ok", "value": payload["x"]}


def test_local_executor_keeps_order():
    out = LocalExecutor(2).map(_square, [{"x": i} for i in range(3)])
    assert [r["value"] for r in out] == [0, 1, 4]


def test_a_killed_or_raising_job_fails_alone():
    out = LocalExecutor(2).map(_die, [{"x": 0}, {"x": 1}, {"x": 2}, {"x": 3}])
    assert out[0] == {"status": "ok", "value": 0}
    assert out[1]["status"] == "failed" and "exit code -9" in out[1]["error"]
    assert out[2]["status"] == "failed" and out[2]["error"] == "RuntimeError: boom"
    assert out[3] == {"status": "ok", "value": 3}
