"""A graceful stop for training loops: SIGTERM (a scheduler's or `kill`'s) or SIGINT (Ctrl-C)
lets the chunk of compiled updates in flight finish, then the loop checkpoints and returns as on
a time budget, so `--resume` continues from that update, not from the last periodic checkpoint.
A second signal acts at once (SIGINT raises KeyboardInterrupt, SIGTERM terminates).

    with GracefulStop() as stop:
        while ...:
            run_a_chunk()
            if stop.requested: break   # then checkpoint

Handlers are installed only in the main thread (Python's rule) and restored on exit; nothing
happens at import.
"""

from __future__ import annotations

import signal
import sys
import threading

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class GracefulStop:
    def __init__(self) -> None:
        self.requested: str | None = None
        """The name of the first signal received ("SIGTERM", "SIGINT"), else None."""
        self._old: dict[int, object] = {}

    def __enter__(self) -> GracefulStop:
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested is not None:  # the second signal: as if no handler were installed
            self._restore()
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            signal.raise_signal(signum)
            return
        self.requested = signal.Signals(signum).name
        print(f"magic-mj: {self.requested} received: stopping after the updates in flight, with a checkpoint "
              "(send it again to stop at once; continue the run with --resume)", file=sys.stderr, flush=True)  # fmt: skip

    def _restore(self) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}

    def __exit__(self, *exc) -> None:
        self._restore()
