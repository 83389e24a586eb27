"""Checkpoints: everything a run needs to continue bit for bit, in one numpy ``.npz`` file.

A checkpoint holds every Taichi field of the simulation's stages (particle state, neighbour
lists, the pressure solver's warm start, rigid bodies, DEM contact history), the solver's clock
and counters, and the run's own state (recorder series so far and where the output schedules
stand). All fields are saved rather than a chosen few: the next step reads some that look like
scratch (the neighbour list built on the predicted positions, the DEM's carried velocities), and
a field added to a stage later is carried without anyone having to remember it.

A checkpoint is keyed to its scene: it stores a description of the scene and the run settings
that shape the results, and a resume refuses one made for another scene or other settings,
naming what differs. Files are written under a temporary name and moved into place with
``os.replace``, so a checkpoint on disk is always whole, even if the run is killed while writing.
"""

import hashlib
import json
import os
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import taichi as ti

from .config import ConfigError
from .outputs import written_whole

FORMAT_VERSION = 1
# Checkpoints kept per run, newest first: the latest may hold the seed of a failure that came
# soon after it, so the one before stays as a second place to start from.
KEEP = 2
PATTERN = "checkpoint_{steps:09d}.npz"
STAGES = ("particles", "cells", "rheology", "mps", "pressure", "wall_guard", "bodies", "dem")  # Simulation attributes
COUNTERS = ("t", "steps", "reduced_steps", "dt_min", "dt_max", "pressure_iterations", "rheology_iterations")


def describe(scene, settings):
    """The scene and run settings a checkpoint is valid for, as canonical JSON. Left out: the
    scene file's path (a copied file is the same scene) and the checkpoint interval (it changes
    when checkpoints are written, not the results)."""
    scene = replace(scene, source="", output=replace(scene.output, checkpoint_interval=None))
    return json.dumps({"scene": asdict(scene), "run": settings}, sort_keys=True)


def scene_key(description):
    return hashlib.sha256(description.encode()).hexdigest()[:16]


def stage_fields(sim):
    """(name, field) for every Taichi field the simulation's stages hold, and the step field."""
    yield "sim.dt", sim.dt
    yield "sim.stopped_step_dt", sim.stopped_step_dt
    for stage in STAGES:
        obj = getattr(sim, stage)
        if obj is None:
            continue
        for name, value in vars(obj).items():
            if isinstance(value, ti.Field):
                yield f"{stage}.{name}", value


def save(folder, sim, description, series, progress):
    """Write a checkpoint of ``sim`` and the run's ``series`` ({name: rows}) and ``progress``
    (JSON-able) into ``folder``; keeps the newest KEEP. Returns the file's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {name: field.to_numpy() for name, field in stage_fields(sim)}
    for name, rows in series.items():
        arrays[f"series.{name}"] = np.asarray(rows, dtype=np.float64)
    meta = {"format": FORMAT_VERSION, "key": scene_key(description), "description": description,
            "counters": {c: getattr(sim, c) for c in COUNTERS}, "progress": progress,
            "series": list(series)}
    arrays["meta"] = np.array(json.dumps(meta))
    path = folder / PATTERN.format(steps=sim.steps)
    write_npz_atomically(path, arrays)
    for old in all_in(folder)[:-KEEP]:
        old.unlink()
    return path


def write_npz_atomically(path, arrays):
    """``arrays`` into ``path`` (.npz), synced to disk and moved into place whole
    (outputs.written_whole): a reader finds the old file or the whole new one, never a part."""
    with written_whole(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())


def all_in(folder):
    """Checkpoint files in ``folder``, oldest first (the step count orders them)."""
    return sorted(Path(folder).glob(PATTERN.replace("{steps:09d}", "*")))


def saved_time(path):
    """A checkpoint's simulated time, read from its header alone (np.load reads an array only
    when asked: a large run's checkpoint is gigabytes)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return json.loads(str(data["meta"]))["counters"]["t"]
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"{path}: not a readable checkpoint ({err})") from None


def newest(folder):
    found = all_in(folder) if Path(folder).is_dir() else []
    return found[-1] if found else None


class Checkpoint:
    """A checkpoint read back: ``meta`` (its JSON header) and ``arrays`` (the saved fields)."""

    def __init__(self, path):
        self.path = Path(path)
        try:
            with np.load(self.path, allow_pickle=False) as data:
                self.arrays = {name: data[name] for name in data.files}
            self.meta = json.loads(str(self.arrays.pop("meta")))
        except (OSError, ValueError, KeyError) as err:
            raise ConfigError(f"{self.path}: not a readable checkpoint ({err})") from None
        if self.meta.get("format") != FORMAT_VERSION:
            raise ConfigError(f"{self.path}: checkpoint format {self.meta.get('format')}, this "
                              f"version reads {FORMAT_VERSION}; start over with --force")

    @property
    def t(self):
        return self.meta["counters"]["t"]

    @property
    def progress(self):
        return self.meta["progress"]

    def series(self):
        return {name: [tuple(row) for row in self.arrays[f"series.{name}"].tolist()]
                for name in self.meta["series"]}

    def check_matches(self, description):
        """Refuse a checkpoint of another scene or other settings, naming what differs."""
        if self.meta["key"] == scene_key(description):
            return
        theirs = flatten(json.loads(self.meta["description"]))
        ours = flatten(json.loads(description))
        differ = sorted(k for k in theirs.keys() | ours.keys() if theirs.get(k) != ours.get(k))
        shown = "; ".join(f"{k}: {theirs.get(k)!r} in the checkpoint, {ours.get(k)!r} now"
                          for k in differ[:3])
        more = f" (and {len(differ) - 3} more)" if len(differ) > 3 else ""
        raise ConfigError(f"--resume: {self.path} was made for another scene or settings: "
                          f"{shown}{more}; resume with the same scene and options, or pass "
                          f"--force to start over")

    def restore(self, sim):
        """Put the saved state into ``sim``, a Simulation freshly built from the same scene."""
        for name, field in stage_fields(sim):
            saved = self.arrays.get(name)
            if saved is None or saved.shape != array_shape(field):
                raise ConfigError(f"{self.path}: field {name} is missing or has another shape; "
                                  f"the checkpoint does not fit this build (start over with --force)")
            field.from_numpy(saved)
        for c in COUNTERS:
            setattr(sim, c, self.meta["counters"][c])
        sim.pressure.restored()  # a checkpoint taken inside a pressure solve goes on from it


def array_shape(field):
    """The shape of ``field.to_numpy()``: the field's own, then a vector's or matrix's elements."""
    shape = tuple(field.shape)
    if isinstance(field, ti.MatrixField):
        shape += (field.n,) if field.ndim == 1 else (field.n, field.m)
    return shape


def flatten(tree, prefix=""):
    """{"a.b[0]": leaf} for a nested dict/list, so two descriptions can be compared key by key."""
    if isinstance(tree, dict):
        items = ((f"{prefix}.{k}" if prefix else k, v) for k, v in tree.items())
    elif isinstance(tree, list):
        items = ((f"{prefix}[{k}]", v) for k, v in enumerate(tree))
    else:
        return {prefix: tree}
    out = {}
    for key, value in items:
        out.update(flatten(value, key))
    return out
