"""The fleet's processes die with their launcher, however it ends (even SIGKILL).

The launcher puts its pid in the environment of every child it starts
(:data:`PARENT_PID_ENV`); each child (``python -m autopilot sim|vessel|bridge``) calls
:func:`bind_to_parent` first thing: Linux's ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` asks the kernel
to send it SIGTERM (its clean stop) when the launcher dies, and if the launcher is already gone
(it died between the fork and the prctl: the parent pid is no longer the one given) the child
stops at once. Elsewhere than Linux, or without the variable, nothing happens.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Mapping

#: the launcher's pid, in the environment of each process it starts
PARENT_PID_ENV = "FLEETPILOT_PARENT_PID"
#: linux/prctl.h
PR_SET_PDEATHSIG = 1


def child_environment(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for a child of this process: ``environ`` (default ours) plus our pid."""
    env = dict(os.environ if environ is None else environ)
    env[PARENT_PID_ENV] = str(os.getpid())
    return env


def bind_to_parent(environ: Mapping[str, str] | None = None) -> bool:
    """Die (SIGTERM) with the launcher named in :data:`PARENT_PID_ENV`; True if bound."""
    text = (os.environ if environ is None else environ).get(PARENT_PID_ENV)
    if not text or not sys.platform.startswith("linux"):
        return False
    try:
        parent = int(text)
    except ValueError:
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent:  # the launcher died before the prctl
        os.kill(os.getpid(), signal.SIGTERM)
    return True
