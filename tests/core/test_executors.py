import os
import signal
from pathlib import Path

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


def _sleep_forever(payload):
    import time

    Path(payload["pidfile"]).write_text(str(os.getpid()))
    time.sleep(600)
    return {"status": "ok"}


def test_workers_exit_when_the_parent_is_killed(tmp_path):
    """A SIGKILLed run leaves no orphan trainers writing into its run directory."""
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    pidfile = tmp_path / "worker.pid"
    script.write_text(
        "import sys, time\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from test_executors import _sleep_forever\n"
        "from pcframework.train.executors import LocalExecutor\n"
        "if __name__ == '__main__':\n"
        f"    LocalExecutor(1).map(_sleep_forever, [{{'pidfile': {str(pidfile)!r}}}])\n"
    )
    parent = subprocess.Popen([sys.executable, str(script)])
    deadline = time.time() + 60
    child = None
    while time.time() < deadline and child is None:
        if pidfile.is_file() and pidfile.read_text():
            child = int(pidfile.read_text())
        time.sleep(0.2)
    assert child is not None
    time.sleep(1.0)  # let the worker import and start its watch thread
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 20
    while time.time() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        os.kill(child, signal.SIGKILL)
        raise AssertionError("worker outlived its parent")


def _environ_and_cwd(payload):
    return {"status": "ok", "value": os.environ.get("PCF_TEST_EXECUTOR_VAR"), "cwd": os.getcwd()}


def test_a_job_sees_the_parents_environment_and_directory_when_it_starts(tmp_path, monkeypatch):
    """Jobs fork from a server started once; what the parent changed since still reaches them."""
    monkeypatch.delenv("PCF_TEST_EXECUTOR_VAR", raising=False)
    first = LocalExecutor(1).map(_environ_and_cwd, [{}])  # starts the fork server
    assert first[0]["value"] is None
    monkeypatch.setenv("PCF_TEST_EXECUTOR_VAR", "set later")
    monkeypatch.chdir(tmp_path)
    later = LocalExecutor(1).map(_environ_and_cwd, [{}])
    assert later[0]["value"] == "set later" and later[0]["cwd"] == str(tmp_path)


def test_jobs_fork_from_a_preloaded_server_where_the_platform_can():
    import multiprocessing as mp

    from pcframework.train.executors import _context

    method = _context().get_start_method()
    assert method == ("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
