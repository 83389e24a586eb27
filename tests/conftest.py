import json
import os

import pytest

# Every test runs on one CPU thread unless it asks for more: float atomics summed by several
# threads land in a different order each run, so a test of a chaotic flow against a tolerance
# would read a different figure every time (the settled still-water start read -3.6 % once,
# -1.24 % and +0.43 % on other two-thread runs). On this 2-core VM one thread is no slower.
# runtime.init reads it; CLI runs started in a subprocess inherit it.
os.environ.setdefault("TDM_THREADS", "1")

from taichi_dem_mps import runtime


@pytest.fixture(params=["float32", "float64"])
def precision(request):
    return request.param


def scene_dict(**solver):
    """A closed box tank 0.4 m x 0.4 m with a water block filling its lower 0.3 m."""
    return {
        "name": "box",
        "duration": 0.1,
        "solver": {"l0": 0.01, "dt": 1e-3, **solver},
        "materials": {"water": {"density": 1000.0, "viscosity": 1e-6}},
        "walls": [{"polygon": [[-0.1, -0.1], [0.5, -0.1], [0.5, 0.5], [0.4, 0.5], [0.4, 0.0],
                               [0.0, 0.0], [0.0, 0.5], [-0.1, 0.5]]}],
        "fluids": [{"material": "water", "box": [[0.0, 0.0], [0.4, 0.3]]}],
    }


@pytest.fixture(autouse=True, scope="session")
def _taichi_quiet():
    yield
    runtime.reset()


@pytest.fixture(autouse=True)
def _fresh_taichi(request):
    """Each test starts Taichi afresh, so the kernels an earlier test compiled load from Taichi's
    offline cache: a second Simulation in one Taichi session has new fields, and its kernels
    compile again (about 3 s a build). A module whose module fixtures hold Taichi fields says
    so with KEEPS_TAICHI_FIELDS = True."""
    if not getattr(request.module, "KEEPS_TAICHI_FIELDS", False):
        runtime.reset()


def toml_value(value):
    """A TOML literal for a scene value (inline tables, so any nesting fits on one line)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(value), repr(value))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are valid in TOML basic strings
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"


def write_scene(path, data):
    """Write a scene dict as a TOML file (one `key = value` line per top-level key)."""
    path.write_text("".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in data.items()))
    return path
