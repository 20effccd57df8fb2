"""Fault injection for the resume tests: ``checkpoint(stage, count)`` kills the process with
SIGKILL when the environment variable ``MAGFLEX_KILL_AT`` names this stage (``"trace:3"``:
at the 3rd traced state; ``"outputs"``: when the outputs are being written).  Without the
variable it does nothing.  Stages: ``calibration``, ``trace``, ``step``, ``outputs``,
``complete``."""
from __future__ import annotations

import os
import signal


def checkpoint(stage: str, count: int | None = None) -> None:
    want = os.environ.get("MAGFLEX_KILL_AT")
    if not want:
        return
    name, _, n = want.partition(":")
    if name == stage and (not n or (count is not None and int(n) == count)):
        os.kill(os.getpid(), signal.SIGKILL)
