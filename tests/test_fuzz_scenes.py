"""Fuzz the scene loader: malformed scenes made from the shipped ones with a fixed seed (keys
deleted, renamed or moved, types swapped, extreme, negative and non-finite numbers, truncated
files) each get one clear message, exit code 2, no traceback and nothing written.

Every mutation below is invalid by construction, so a scene that is accepted is a loader bug.
The CLI's main() runs in-process for speed (with the stepping replaced by a failure, so an
accepted scene cannot start a run); a handful go through a real subprocess.
"""

import copy
import math
import random
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from conftest import write_scene
from taichi_dem_mps import scene as cli
from taichi_dem_mps.config import TOP_KEYS

SCENES = Path(__file__).resolve().parent.parent / "scenes"
SEED = 20240607
PER_KIND = 4  # mutations of each kind per shipped scene

# Keys without a default (path patterns; '*' matches a material name or a list index).
REQUIRED = ("name", "duration", "materials", "walls", "materials.*.density", "materials.*.viscosity",
            "walls.*.polygon", "fluids.*.material", "fluids.*.box", "bodies.*.material",
            "bodies.*.centre")
# Numbers that must be > 0 (or, for counts, >= their minimum), with values that break that.
POSITIVE = {"duration": -1.0, "solver.l0": 0.0, "solver.dt": -1e-3, "materials.*.density": -1000.0,
            "materials.*.viscosity": -1e-6, "output.interval": 0.0, "output.front.column_width": -0.25,
            "output.bottom_pressure.depth": 0.0, "bodies.*.particles": 1, "dem.substeps": 0}
# Values past any sensible range, by where they go: each must be refused, not crash or hang.
EXTREME = {"solver.l0": [1e-300, 1e300], "duration": [1e300], "output.interval": [1e-300],
           "bodies.*.particles": [2 ** 62], "dem.substeps": [2 ** 62], "fluids.*.box": [[[0, 0], [1e300, 1e300]]],
           "bodies.*.centre": [[1e300, 0.1], [0.2, -1e300]]}
# Whole new keys with extreme values (absent from the shipped scenes).
EXTREME_NEW = {("solver", "max_pressure_iterations"): 2 ** 62,
               ("output", "checkpoint_interval"): 1e-300}
SWAPS = {"number": 7.5, "bool": True, "string": "seven", "list": [1, "two"], "table": {"x": 1}}


def type_class(value):
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    return {str: "string", list: "list", dict: "table"}[type(value)]


def walk(tree, prefix=()):
    """(path, value) of every key and list item below the top, depth first."""
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for key, value in items:
        yield prefix + (key,), value
        yield from walk(value, prefix + (key,))


def dotted(path):
    """The path as a key pattern: list indices and material names as '*'."""
    return ".".join("*" if isinstance(k, int) or (n == 1 and path[0] == "materials") else str(k)
                    for n, k in enumerate(path))


def label(path):
    return ".".join(map(str, path))


def get_parent(data, path):
    node = data
    for key in path[:-1]:
        node = node[key]
    return node


def with_value(data, path, value):
    out = copy.deepcopy(data)
    get_parent(out, path)[path[-1]] = value
    return out


def without(data, path):
    out = copy.deepcopy(data)
    del get_parent(out, path)[path[-1]]
    return out


def renamed(data, path, new):
    out = copy.deepcopy(data)
    parent = get_parent(out, path)
    parent[new] = parent.pop(path[-1])
    return out


def mutations(name, rng):
    """(label, dict or text) malformed versions of one shipped scene."""
    text = (SCENES / f"{name}.toml").read_text()
    data = tomllib.loads(text)
    entries = list(walk(data))
    keyed = [(p, v) for p, v in entries if not isinstance(p[-1], int)]
    numbers = [(p, v) for p, v in entries if type_class(v) == "number"]
    pick = lambda pool: rng.sample(pool, min(PER_KIND, len(pool)))  # noqa: E731

    for p, _ in pick([(p, v) for p, v in keyed if dotted(p) in REQUIRED]):
        yield f"delete {label(p)}", without(data, p)
    for p, _ in pick(keyed):
        yield f"rename {label(p)}", renamed(data, p, f"{p[-1]}_x")
    for p, v in pick(entries):
        swap = rng.choice([k for k in SWAPS if k != type_class(v)])
        yield f"swap {label(p)} to a {swap}", with_value(data, p, SWAPS[swap])
    for p, _ in pick(numbers):
        bad = rng.choice([math.nan, math.inf, -math.inf])
        yield f"{label(p)} = {bad}", with_value(data, p, bad)
    for p, _ in pick([(p, v) for p, v in keyed if dotted(p) in POSITIVE]):
        yield f"{label(p)} out of range", with_value(data, p, POSITIVE[dotted(p)])
    for p, _ in [(p, v) for p, v in keyed if dotted(p) in EXTREME]:
        for value in EXTREME[dotted(p)]:
            yield f"{label(p)} = {value!r}", with_value(data, p, value)
    for (table, key), value in EXTREME_NEW.items():
        yield f"new {table}.{key} = {value!r}", with_value(data, (table,), {**data.get(table, {}), key: value})
    nested = [(p, v) for p, v in keyed if len(p) >= 2 and p[-1] not in TOP_KEYS]
    for p, v in pick(nested):
        moved = without(data, p)
        moved[p[-1]] = v
        yield f"move {label(p)} to the top", moved
    for p, v in pick([(p, v) for p, v in keyed if isinstance(v, (dict, list))]):
        yield f"nest {label(p)} in itself", with_value(data, p, {p[-1]: v})
    cuts = [k for k in range(1, len(text)) if not parses_to_a_scene(text[:k])]
    for k in rng.sample(cuts, PER_KIND):
        yield f"truncate at byte {k}", text[:k]


def parses_to_a_scene(text):
    """True if a cut-off file is still TOML with every required top-level key (then it might be
    a valid scene, so it is not used)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return False
    return all(key in data for key in ("name", "duration", "materials", "walls"))


def cases():
    rng = random.Random(SEED)
    out = []
    for name in sorted(p.stem for p in SCENES.glob("*.toml")):
        for label, scene in mutations(name, rng):
            out.append((f"{name}: {label}", scene))
    return out


CASES = cases()


def write_case(tmp_path, scene):
    path = tmp_path / "scene.toml"
    if isinstance(scene, str):
        path.write_text(scene)
    else:
        write_scene(path, scene)
    return path


def assert_one_message(stderr, label):
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), f"{label}: {stderr!r}"
    assert "Traceback" not in stderr


def test_there_are_at_least_100_cases():
    assert len(CASES) >= 100
    assert len({label for label, _ in CASES}) == len(CASES)


def test_every_malformed_scene_is_refused_with_one_message(tmp_path, monkeypatch, capsys):
    def accepted(*args):
        raise AssertionError("the scene was accepted and started to run")

    monkeypatch.setattr(cli, "simulate", accepted)
    failures = []
    for k, (label, scene) in enumerate(CASES):
        folder = tmp_path / f"case{k}"
        folder.mkdir()
        path = write_case(folder, scene)
        out = folder / "out"
        try:
            code = cli.main([str(path), "--out", str(out), "--no-video", "--quiet"])
        except BaseException as err:  # noqa: BLE001 - any escape is what this test looks for
            code = f"raised {type(err).__name__}: {err}"
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.strip()]
        if code != 2 or len(lines) != 1 or not lines[0].startswith("error: ") or "Traceback" in err:
            failures.append(f"{label}: exit {code}, stderr {err!r}")
        elif sorted(p.name for p in folder.iterdir()) != ["scene.toml"]:
            failures.append(f"{label}: left {sorted(p.name for p in folder.iterdir())}")
    assert not failures, f"{len(failures)} of {len(CASES)} cases:\n" + "\n".join(failures)


# A spread of kinds, and two that used to end in a traceback (a lattice too large for numpy, a
# clast of 2^62 particles).
THROUGH_A_PROCESS = [CASES[k][0] for k in range(0, len(CASES), 30)] + [
    "dam_break: solver.l0 = 1e-300", "drop_test: bodies.0.particles = 4611686018427387904"]


@pytest.mark.parametrize("label", THROUGH_A_PROCESS)
def test_malformed_scene_through_a_real_process(label, tmp_path):
    scene = dict(CASES)[label]
    path = write_case(tmp_path, scene)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", str(path), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, f"{label}: {proc.stderr}"
    assert_one_message(proc.stderr, label)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]
