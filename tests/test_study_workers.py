"""Pool workers of `torchins run --workers N` end when their parent process is killed."""
import os
import signal
import subprocess
import sys
import time

CHILD = r"""
import sys, time
from torchins.study.executor import process_pool
pool = process_pool(1)
print(pool.submit(__import__("os").getpid).result(), flush=True)  # the worker's pid
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its new parent) is gone for our purpose
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


def test_workers_exit_when_the_parent_is_killed():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root)
    p = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True, env=env)
    worker = int(p.stdout.readline())
    assert _alive(worker)
    p.send_signal(signal.SIGKILL)
    p.wait()
    deadline = time.time() + 15
    while _alive(worker) and time.time() < deadline:
        time.sleep(0.2)
    assert not _alive(worker), "the pool worker outlived its killed parent"
