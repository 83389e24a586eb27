"""Where a run writes: its result folder, the partial folder it fills first, its CSV series.

A run writes into ``.NAME.partial/`` beside its target and moves it into place at the end, so a
finished run is never half-written. A run that stops early (a failure, SIGINT or SIGTERM)
leaves that folder with its readable partial outputs and its checkpoints (``checkpoints/``),
from which ``--resume`` continues.
"""

import contextlib
import csv
import errno
import os
import shutil
import socket
import sys
import tempfile
from pathlib import Path

import numpy as np

from .config import ConfigError
from .interrupts import Interrupted

REPO_RENDERS = Path(__file__).resolve().parent.parent / "renders"
CACHE_DIR = REPO_RENDERS / ".cache"  # the packing cache's default home
CHECKPOINTS = "checkpoints"  # subfolder of the partial folder
EXIT_FAILED = 3  # a simulation failure: the same scene would fail again, so no resume hint


def result_folder(scene, args):
    """The folder a run's results end up in (--out, or renders/NAME/). Refused before anything
    is built: a file in its place (--force replaces folders only), a folder that exists without
    --force, and a parent that cannot be made or written in (a read-only disk, no permission):
    otherwise a whole run would end in a traceback at its first write."""
    target = args.out if args.out is not None else REPO_RENDERS / scene.name
    if target.exists() and not target.is_dir():
        raise ConfigError(f"--out: {target} is a file, not a folder; name a folder or a path that does not exist")
    if target.exists() and not args.force:
        raise ConfigError(f"--out: {target} already exists; pass --force to replace it")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=target.parent):
            pass
    except OSError as err:
        raise ConfigError(f"--out: cannot write in {target.parent}: {err.strerror or err}") from None
    return target


class OutputLock:
    """Holds ``.NAME.lock`` beside a run's target while the run writes: two runs into one folder
    would overwrite each other's partial files. The lock names its holder's pid and host; a
    second run into a folder whose holder lives is refused (ConfigError), and a lock left by a
    process of this host that is gone (a SIGKILL) is taken over, with a message. The lock goes
    when the run ends, however it ends."""

    def __init__(self, target):
        self.target = target
        self.path = target.parent / f".{target.name}.lock"
        self.held = False

    def __enter__(self):
        me = f"{os.getpid()} {socket.gethostname()}"
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                self._take_over_if_stale()
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(me + "\n")
            self.held = True
            return self
        raise ConfigError(f"--out: {self.path} could not be taken")

    def _take_over_if_stale(self):
        try:
            pid, host = self.path.read_text().split()
        except (OSError, ValueError):  # gone meanwhile, or half-written: treat as stale
            pid, host = "0", socket.gethostname()
        if host != socket.gethostname() or pid_alive(int(pid)):
            raise ConfigError(f"--out: another run (pid {pid} on {host}) is writing into {self.target}; "
                              f"wait for it to end, or choose another --out")
        print(f"taking over {self.path}: its run (pid {pid}) is no longer running", file=sys.stderr)
        self.path.unlink(missing_ok=True)

    def __exit__(self, *exc):
        if self.held:
            self.path.unlink(missing_ok=True)
        return False


def pid_alive(pid):
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def partial_folder(target):
    """Where a run writes until it has finished: beside the target, hidden, under a name that a
    later ``--resume`` of the same target finds."""
    return target.parent / f".{target.name}.partial"


def prepare_work_folder(work, args, description):
    """Make the folder a fresh run writes into, or find the checkpoint a resumed one continues
    from (returned; None for a fresh run). An unfinished run's folder that holds a checkpoint
    is replaced only with --force; one without a checkpoint holds nothing to resume."""
    from .checkpoint import Checkpoint, newest, saved_time
    saved = newest(work / CHECKPOINTS)
    if args.resume:
        if saved is None:
            raise ConfigError(f"--resume: no checkpoint in {work / CHECKPOINTS} to continue from")
        ckpt = Checkpoint(saved)
        ckpt.check_matches(description)
        return ckpt
    if saved is not None and not args.force:
        raise ConfigError(f"{work} holds an unfinished run (checkpoint at t = {saved_time(saved):.4f} s); "
                          f"pass --resume to continue it or --force to start over (its results so far: "
                          f"python -m taichi_dem_mps.scene --recover {work})")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    return None


def whole_name(path):
    """The temporary name written_whole writes ``path`` under."""
    path = Path(path)
    return path.with_name(f".{path.stem}.writing{path.suffix}")


@contextlib.contextmanager
def written_whole(path):
    """Yields a temporary path beside ``path`` (hidden, with its suffix, so writers that go by
    the suffix choose the same format) that is moved onto ``path`` once the block ends: a
    writer stopped by a full disk leaves no truncated or empty file under the final name."""
    tmp = whole_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_series(folder, recorder, rows):
    with written_whole(folder / f"{recorder.name}.csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(recorder.header)
        for row in rows:
            w.writerow([f"{v:.9g}" for v in row])


def write_all_series(folder, recorders, series):
    for r in recorders:
        write_series(folder, r, series[r.name])


def write_final_state(folder, sim):
    """final_state.npz: every particle's x, v, p, kind and body at the end, and x0 at t = 0."""
    snap = sim.particles.snapshot()
    with written_whole(folder / "final_state.npz") as tmp:
        np.savez(tmp, x0=sim.layout.x, **{k: snap[k] for k in ("x", "v", "p", "kind", "body")})


def publish(work, target):
    """Move a finished run's folder into place, without its checkpoints (nothing left to
    resume), replacing an older result."""
    shutil.rmtree(work / CHECKPOINTS, ignore_errors=True)
    if target.exists():
        shutil.rmtree(target)
    work.rename(target)


def output_error(err):
    """One phrase for an OSError met while writing: the file and the system's reason."""
    name = Path(err.filename).name if getattr(err, "filename", None) else None
    if name and name.startswith(".") and ".writing" in name:  # written_whole's temporary name
        name = name[1:].replace(".writing", "", 1)
    what = f" {name}" if name else " an output"
    reason = (err.strerror or os.strerror(err.errno)) if err.errno else str(err)
    full = " (the disk is full)" if err.errno in (errno.ENOSPC, errno.EDQUOT) else ""
    return f"could not write{what}: {reason}{full}"


class Stopped(Exception):
    """A run that ended early, leaving its partial outputs (and checkpoints) in its work folder."""

    def __init__(self, message, exit_code, resumable):
        super().__init__(message)
        self.exit_code = exit_code
        self.resumable = resumable


def stopped(err, sim, work):
    """The Stopped report for a failure, an interruption or an output that could not be
    written (a full disk: an OSError): what happened, where the partial run lies and which
    checkpoint it can go on from."""
    from .checkpoint import newest, saved_time
    saved = newest(work / CHECKPOINTS)
    if saved is None:
        where = (f"partial outputs in {work}; no checkpoint was written (set "
                 f"output.checkpoint_interval or --checkpoint-every to keep some)")
    else:
        where = f"partial outputs in {work}; last good checkpoint {saved} (t = {saved_time(saved):.4f} s)"
    if isinstance(err, Interrupted):
        inside = " (inside the next step's pressure solve, kept half done)" if sim.pressure.stopped_inside else ""
        return Stopped(f"{err} at step {sim.steps}, t = {sim.t:.4f} s{inside}; {where}", err.exit_code, True)
    if isinstance(err, OSError):
        # the run itself is sound: with room on the disk it goes on from the checkpoint
        return Stopped(f"{output_error(err)} at step {sim.steps}, t = {sim.t:.4f} s; {where}; make room "
                       f"(or fix the disk) and resume", EXIT_FAILED, True)
    # The checkpoint is for inspection: resuming from it would fail the same way.
    return Stopped(f"simulation stopped: {err}\n{where}", EXIT_FAILED, False)
