"""SIGINT and SIGTERM as an exception, for the long-running commands (runtime, world simulator)."""

from __future__ import annotations

import contextlib
import signal


class Interrupted(BaseException):
    """SIGINT/SIGTERM as an exception. A BaseException, like KeyboardInterrupt, so that the
    ``except Exception`` guards around frame decoding never swallow a stop request."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def signals_raise_interrupted():
    """Within the block SIGINT and SIGTERM raise :class:`Interrupted`; the previous handlers
    come back afterwards."""
    def on_signal(signum, _frame):
        raise Interrupted(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
