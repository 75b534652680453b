"""Imported by the Dask forkserver as it starts: the workers it forks then ignore a terminal's Ctrl-C.

A Ctrl-C at a terminal reaches the whole process group. The batch handles it
(:mod:`depthfix.interrupts`), but each Dask worker would stop with a
``KeyboardInterrupt`` traceback. :func:`depthfix.campaign.cluster.run_dask`
starts the ``multiprocessing`` forkserver with :data:`SERVER_FLAG` in its
environment and this module among its preloads. The server imports it before
it serves, so SIGINT is ignored there, and ``multiprocessing.forkserver``
gives each process it forks the server's own handlers: this ``SIG_IGN``. The
server removes the flag from its environment, so its workers do not carry
it. Imported anywhere else (no flag), it does nothing.
"""

from __future__ import annotations

import os
import signal

__all__ = ["SERVER_FLAG"]

SERVER_FLAG = "DEPTHFIX_DASK_FORKSERVER"
"""The environment variable, ``"1"``, that the server starts with."""

if os.environ.pop(SERVER_FLAG, None) == "1":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
