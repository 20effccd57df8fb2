"""Progress bars (tqdm) for long work: shown on a terminal, silent in logs and pipes."""
from __future__ import annotations

import sys

from tqdm.auto import tqdm


def progress(iterable, desc: str, total=None, enable: bool | None = None):
    """``iterable`` wrapped in a tqdm bar labelled ``desc``.

    ``enable=None`` shows the bar only when standard error is a terminal (CI logs and
    pipes stay clean); ``True``/``False`` force it.
    """
    if enable is None:
        enable = sys.stderr.isatty()
    return tqdm(iterable, desc=desc, total=total, disable=not enable, leave=False)
