"""Worker processes that die with the process that started them.

The simulator's process pools (``bench-nav --jobs``, ``collect --workers``) each hold a MuJoCo
model and the policy (~0.5 GB). When their parent is killed (SIGKILL, an OOM kill, a runner
that kills only its child) ``multiprocessing`` never tells them: they wait on their task pipe
forever (seen: five such workers left for two hours). Each worker asks the kernel for SIGKILL
when its parent dies. The service's fit workers do the same (``service.jobs.die_with_parent``,
the twin of this function; the client may not import the service).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys

#: exit status of a worker that found its parent already gone
ORPHANED = 70


def die_with_parent(parent_pid: int) -> None:
    """A pool initializer: SIGKILL this process when its parent dies (``PR_SET_PDEATHSIG``,
    Linux; elsewhere a no-op), and exit now if the parent already has."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    if os.getppid() != parent_pid:  # the parent died before the line above ran
        os._exit(ORPHANED)
