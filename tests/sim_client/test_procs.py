"""sim_client.procs: a pool worker dies with the process that started it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from tests.helpers import ROOT

#: the parent: a spawn pool like bench-nav's, one task that sleeps; prints the worker's pid
PARENT = textwrap.dedent("""
    import multiprocessing as mp, os, sys, time
    from concurrent.futures import ProcessPoolExecutor
    from sim_client.procs import die_with_parent

    def nap():
        print(os.getpid(), flush=True)
        time.sleep(120)

    if __name__ == "__main__":
        init = die_with_parent if sys.argv[1] == "1" else None
        args = (os.getpid(),) if init else ()
        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=init,
                                 initargs=args) as pool:
            pool.submit(nap)
            time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("tied", [True, False])
def test_a_pool_worker_dies_when_its_parent_is_killed(tmp_path, tied: bool) -> None:
    """SIGKILL the parent: the tied worker is gone within seconds; the untied one (the
    behaviour before) is still there, which is what the tie is for."""
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script), "1" if tied else "0"],
                              stdout=subprocess.PIPE, text=True, cwd=ROOT,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    worker = 0
    try:
        assert parent.stdout is not None
        worker = int(parent.stdout.readline())
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _alive(worker) is not tied
    finally:
        parent.kill()
        if worker and _alive(worker):
            os.kill(worker, signal.SIGKILL)
