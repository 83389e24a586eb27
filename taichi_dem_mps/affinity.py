"""The core a one-thread run keeps to: claimed among this user's runs, so that two runs side by
side take two cores.

Taichi's CPU backend hands every parallel loop of a kernel to its thread pool and waits for it,
with one thread too: the thread that launches never runs a task itself (taichi/system/
threading.cpp), so each loop is a hand-over between two threads, some 26 a step. Left free, the
scheduler wakes the pool's thread on the other, idle core, and on a virtual machine an idle core
must itself be woken first. Pinned to one core, each hand-over is a switch on that core. Measured
on this project's 2-core VM (python -m taichi_dem_mps.bench affinity, docs/performance.md): the
one-thread speed cases run 1.06-1.17x faster pinned on a quiet host and 1.3-1.5x on a busy one.
The arithmetic is the same, so the results are bit for bit those of a free run.

A pinned process's children inherit its one core. The scene runner's own children (ensemble
members, runs a test or a bench starts) read the mask it had before from the environment and
take it back (``TDM_CPUS_BEFORE_PIN``); others (ffmpeg) are started inside ``unpinned``.
``TDM_PIN=0`` leaves every run free (for a core that another program keeps busy: a pinned run
cannot move off it).
"""

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .config import ConfigError

try:
    import fcntl
except ImportError:  # not a POSIX system: nothing is pinned
    fcntl = None

BEFORE_PIN = "TDM_CPUS_BEFORE_PIN"  # the cores a pinned run could use, for its children

_claim = None  # (core, the claim's open file, the cores before)


def pin():
    """Keep this thread, and the threads it starts next (Taichi's pool, at ti.init), to one core
    that no other pinned run of this user holds. Returns the core, or None where none is free,
    the system cannot pin, TDM_PIN is 0 or there is one core only: the run is then free (a
    pinned parent's one core given back)."""
    global _claim
    if _claim is not None:
        return _claim[0]
    if fcntl is None or not hasattr(os, "sched_setaffinity"):
        return None
    if wanted():
        try:
            before = cores_before()
            for core in preferred_order(before) if len(before) > 1 else ():
                held = claim(core)
                if held is not None:
                    os.sched_setaffinity(0, {core})
                    os.environ[BEFORE_PIN] = ",".join(str(c) for c in sorted(before))
                    _claim = (core, held, before)
                    return core
        except OSError:  # no claims folder to write, a core taken away: run free
            pass
    unpin()
    return None


def pinned_core():
    """The core this process keeps to, None where it is free."""
    return None if _claim is None else _claim[0]


def unpin():
    """Release this process's claim and give this thread back the cores it had before it pinned,
    or before the pinned run that started it did."""
    global _claim
    if not hasattr(os, "sched_setaffinity"):
        return
    if _claim is not None:
        _, held, before = _claim
        _claim = None
        os.close(held)
    else:
        before = inherited_cores()
        if before is None:
            return
    os.environ.pop(BEFORE_PIN, None)
    try:
        os.sched_setaffinity(0, before)
    except OSError:  # a core gone meanwhile (a container's cgroup changed): keep what there is
        pass


@contextmanager
def unpinned():
    """Start a child process (ffmpeg) inside this: it gets every core the run had before it
    pinned, and the run keeps its core."""
    if _claim is None:
        yield
        return
    core, _, before = _claim
    os.sched_setaffinity(0, before)
    try:
        yield
    finally:
        os.sched_setaffinity(0, {core})


def wanted():
    """Whether to pin: unless TDM_PIN is 0. Any other value than 0 or 1 is refused by name."""
    value = os.environ.get("TDM_PIN", "1").strip()
    if value not in ("0", "1"):
        raise ConfigError(f"TDM_PIN must be 0 (leave runs free) or 1 (pin one-thread runs), got {value!r}")
    return value == "1"


def cores_before():
    """The cores this process may use: those of the pinned run that started it (inherited
    with its one core), else its own."""
    return inherited_cores() or os.sched_getaffinity(0)


def inherited_cores():
    """The cores a pinned parent had before it pinned, where this process still holds only the
    parent's one core; None otherwise."""
    named = os.environ.get(BEFORE_PIN)
    if not named:
        return None
    try:
        before = {int(c) for c in named.split(",")}
    except ValueError:
        return None
    now = os.sched_getaffinity(0)
    return before if len(now) == 1 and now <= before else None


def preferred_order(cores):
    """The core this process runs on first (where the scheduler put it, likely the idler one),
    then the others."""
    here = current_core()
    return sorted(cores, key=lambda c: (c != here, c))


def stat_field(number):
    """Field ``number`` (counted from 1, as proc(5) does) of /proc/self/stat as an int; None
    where the system has none. Fields 1 and 2 (pid, name) are not asked for: the name may hold
    spaces, so the rest are counted from after its closing parenthesis."""
    try:
        return int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[number - 3])
    except (OSError, IndexError, ValueError):
        return None


def current_core():
    """The core this process last ran on, None where unknown."""
    return stat_field(39)


def claims_folder():
    return Path(tempfile.gettempdir()) / f"taichi-dem-mps-cores-{os.getuid()}"


def claim(core):
    """An open, exclusively locked claim file for ``core`` (None if another run holds it). The
    lock goes with the process, however it ends; children do not inherit it."""
    folder = claims_folder()
    folder.mkdir(mode=0o700, exist_ok=True)
    held = os.open(folder / f"core{core}", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(held)
        return None
    return held
