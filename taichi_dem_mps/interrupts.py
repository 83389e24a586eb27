"""Stopping a run cleanly on SIGINT (Ctrl-C) or SIGTERM (``kill``, a batch scheduler's limit).

While a ``StopOnSignal`` is active the first of these signals only asks for a stop: the run
finishes the step it is in, writes a checkpoint, closes its CSV and video files and exits with
128 + the signal number (130 for SIGINT, 143 for SIGTERM: the shell's convention). The handlers
then go back to the previous ones, so a second signal stops the process at once.
"""

import functools
import signal
import sys

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(Exception):
    """A run stopped on request after a whole step."""

    def __init__(self, signum):
        self.signum = signum
        self.name = signal.Signals(signum).name
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {self.name}")


class SolveStopped(Exception):
    """A stop asked for inside a long pressure solve, between two of its launches: the step
    is left half done, its state in the fields, for a checkpoint to keep and a resume to
    finish (pressure.PressureSolver.solve)."""


class StopOnSignal:
    """Context manager; calling it says whether a stop has been asked for."""

    def __init__(self):
        self.signum = None
        self.previous = {}

    def __enter__(self):
        self.previous = {s: signal.signal(s, self._ask) for s in SIGNALS}
        return self

    def __exit__(self, *exc):
        self._restore()
        return False

    def __call__(self):
        return self.signum is not None

    def name(self):
        return signal.Signals(self.signum).name

    def _ask(self, signum, frame):
        self.signum = signum
        self._restore()

    def _restore(self):
        for s, handler in self.previous.items():
            signal.signal(s, handler)
        self.previous = {}

    def raise_if_asked(self):
        if self.signum is not None:
            raise Interrupted(self.signum)


class RaiseOnSignal:
    """Context manager for a phase with nothing to save (settling the pile, building): SIGINT
    or SIGTERM raise Interrupted at once, so the caller cleans up and says so instead of a
    KeyboardInterrupt traceback, or, for SIGTERM, a silent death that leaves its folder."""

    def __enter__(self):
        self.previous = {s: signal.signal(s, self._raise) for s in SIGNALS}
        return self

    def __exit__(self, *exc):
        for s, handler in self.previous.items():
            signal.signal(s, handler)
        return False

    @staticmethod
    def _raise(signum, frame):
        raise Interrupted(signum)


def exits_cleanly(kept):
    """Decorator for a command's ``main``: SIGINT (Ctrl-C) or SIGTERM anywhere in it, outside
    a phase that handles them itself (a run's stepping saves a checkpoint first), ends it with
    one line, the signal's name and ``kept`` (what the command leaves and how to go on), and
    exit status 128 + the signal number, instead of a KeyboardInterrupt traceback or, for
    SIGTERM, a silent death. A KeyboardInterrupt from before the handlers were in place (or
    from a library that put its own back) ends the same way."""
    def wrap(main):
        @functools.wraps(main)
        def run(*args, **kwargs):
            try:
                with RaiseOnSignal():
                    return main(*args, **kwargs)
            except Interrupted as err:
                signum = err.signum
            except KeyboardInterrupt:
                signum = signal.SIGINT
            stop = Interrupted(signum)
            print(f"{stop}; {kept}", file=sys.stderr)
            return stop.exit_code
        return run
    return wrap
