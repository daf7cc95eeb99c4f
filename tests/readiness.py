"""Waiting for something a test started (a server, a viewer, a subprocess) to be ready.

A fixed short deadline measures the machine, not the code: on a machine loaded 8 deep (a training
run, parallel jobs) a server that starts in 6 s takes a minute or more. So a start-up is waited for
as long as the thing is still alive, up to a generous ceiling, and a process that exits fails the
wait at once with what it printed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

# Only for something that neither answers nor exits: a hung start-up.
READY_CEILING_S = 300.0


class NotReady(AssertionError):
    pass


def wait_ready(
    probe: Callable[[], T | None],
    alive: Callable[[], bool],
    what: str,
    ceiling: float = READY_CEILING_S,
    every: float = 0.2,
    output: Callable[[], str] | None = None,
) -> T:
    """Call `probe` until it returns something truthy (that is returned). `alive` says whether the
    thing being waited for still runs: once it does not, the wait fails at once (after one last
    probe), with `output()` (its log) in the message."""
    start = time.monotonic()
    while True:
        value = probe()
        if value:
            return value
        if not alive():
            value = probe()  # it may have answered and then exited
            if value:
                return value
            tail = output()[-3000:] if output else ""
            raise NotReady(f"{what} exited before it was ready ({time.monotonic() - start:.1f} s)\n{tail}")
        if time.monotonic() - start > ceiling:
            tail = output()[-3000:] if output else ""
            raise NotReady(f"{what} was not ready after {ceiling:.0f} s, and still runs\n{tail}")
        time.sleep(every)
