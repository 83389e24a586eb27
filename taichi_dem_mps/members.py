"""What a Dask worker runs for an ensemble (ensemble.py): one member's process, and stopping
an ensemble's members. A module of its own, imported by the workers: a task names its
function by module, and the ensemble's command runs as ``__main__``."""

import ctypes
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

LOG_LINES = 3  # the lines of a failed member's log its record keeps, when no error line is found

# This worker's member processes by pid, and the ensembles asked to stop (by token): a member
# of a stopped ensemble that had not started its process yet does not start one.
RUNNING = {}
STOPPED = set()
LOCK = threading.Lock()


def die_with_parent():
    """In the member's process before it starts (Linux): SIGTERM when the worker thread that
    started it dies, so a killed ensemble leaves no member running on."""
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def run_member(command, log_path, token):
    """Runs one member (the scene runner with ``command``) in its own process, printing into
    ``log_path``; returns its exit status, wall time and, when it failed, its message."""
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        with LOCK:
            if token in STOPPED:
                return {"returncode": 128 + signal.SIGTERM, "wall_s": 0.0, "message": "not started: the ensemble stopped"}
            proc = subprocess.Popen([sys.executable, "-m", "taichi_dem_mps.scene", *command], stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    preexec_fn=die_with_parent if sys.platform == "linux" else None)
            RUNNING[proc.pid] = [proc, token, False]
        try:
            code = proc.wait()
        finally:
            with LOCK:
                RUNNING.pop(proc.pid, None)
    return {"returncode": code, "wall_s": time.perf_counter() - t0,
            "message": failure_message(Path(log_path).read_text()) if code else None}


def stop_members(token):
    """Stops the ensemble ``token``'s members on this worker: those not started do not start,
    and each running one gets one SIGTERM (it finishes its step, writes its partial series and
    exits: the scene runner's stop; a second signal would kill it at once). Returns how many
    still run."""
    with LOCK:
        STOPPED.add(token)
        mine = [entry for entry in RUNNING.values() if entry[1] == token]
        for entry in mine:
            if not entry[2]:
                entry[0].send_signal(signal.SIGTERM)
                entry[2] = True
        return len(mine)


def failure_message(log):
    """What a failed run said: from its first error line on, or its last lines."""
    lines = [line for line in log.splitlines() if line.strip()]
    marks = ("error:", "simulation stopped:", "interrupted by", "Traceback")
    start = next((k for k, line in enumerate(lines) if line.startswith(marks)), max(len(lines) - LOG_LINES, 0))
    return "\n".join(lines[start:])
