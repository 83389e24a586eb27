"""Scene files (TOML) read into typed, validated configuration objects.

Everything a user can get wrong is caught here, at the edge, with one message that names the key
path and what is allowed; the physics never sees text.

Each key is declared once, as a field of the dataclass its table is read into (``key``): its
default, the check that reads it, its unit and its meaning. The loader takes the keys a table
allows from there, and ``python -m taichi_dem_mps.scene_reference`` writes docs/scenes.md from the
same declarations.
"""

import difflib
import math
import re
import sys
from dataclasses import MISSING, dataclass, field, fields, replace
from functools import partial
from pathlib import Path

from . import memory

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"


class ConfigError(ValueError):
    """A scene the program cannot run; the message names the key and what is allowed."""


# Sizes no run can reach are refused when the scene is read, before anything is allocated:
# a run's memory against the machine's (memory.py), and:
# A choice: far past any run's needs (the shipped dam break records 100 samples in its 1 s).
MAX_RECORDS = 1_000_000
MAX_KERNEL_INT = 2 ** 31 - 1  # Taichi kernels take 32-bit integer arguments


# ----------------------------------------------------------------------------- value checks

def _suggest(key, allowed):
    close = difflib.get_close_matches(key, allowed, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _join(path, key):
    return f"{path}.{key}" if path else key


def _check_keys(table, allowed, path):
    if not isinstance(table, dict):
        raise ConfigError(f"{path or 'scene'}: expected a table, got {type(table).__name__}")
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{_join(path, key)}: unknown key{_suggest(key, allowed)}; allowed: "
                              f"{', '.join(sorted(allowed))}")


def _number(value, path, *, positive=False, minimum=None, maximum=None, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{path}: expected {kind}, got {value!r}")
    if integer and not isinstance(value, int):
        raise ConfigError(f"{path}: expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{path}: must be finite, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{path}: must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{path}: must be >= {minimum}, got {value!r}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{path}: must be <= {maximum}, got {value!r}")
    return int(value) if integer else float(value)


def _string(value, path, choices=None):
    if not isinstance(value, str):
        raise ConfigError(f"{path}: expected a string, got {value!r}")
    if choices is not None and value not in choices:
        raise ConfigError(f"{path}: must be one of {', '.join(choices)}; got {value!r}")
    return value


def _boolean(value, path):
    if not isinstance(value, bool):
        raise ConfigError(f"{path}: expected true or false, got {value!r}")
    return value


def _point(value, path):
    if not isinstance(value, list) or len(value) != 2:
        raise ConfigError(f"{path}: expected a point [x, y] in metres, got {value!r}")
    return (_number(value[0], f"{path}[0]"), _number(value[1], f"{path}[1]"))


def _number_list(value, path, **limits):
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: expected a non-empty list of numbers, got {value!r}")
    return tuple(_number(v, f"{path}[{k}]", **limits) for k, v in enumerate(value))


def _list_of_tables(value, path):
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ConfigError(f"{path}: expected an array of tables ([[{path}]])")
    return value


@dataclass(frozen=True)
class Check:
    """How a key's value is read: ``read(value, path, **context)`` returns it checked or raises
    ConfigError. ``kind`` and ``rule`` name its type and allowed values in the reference;
    ``keys`` are the keys of the table (or of each table) the value holds."""
    read: object
    kind: str
    rule: str = ""
    keys: tuple = ()

    def __call__(self, value, path, **context):
        return self.read(value, path, **context)


def _figure(x):
    return format(x, "g") if isinstance(x, float) else str(x)


def number(*, positive=False, minimum=None, maximum=None, integer=False):
    """The Check of a finite number within the given bounds."""
    bounds = (["> 0"] if positive else []) + [f"{op} {_figure(x)}" for op, x in
                                              ((">=", minimum), ("<=", maximum)) if x is not None]
    read = partial(_number, positive=positive, minimum=minimum, maximum=maximum, integer=integer)
    return Check(read, "integer" if integer else "float", ", ".join(bounds))


def choice(choices=None):
    """The Check of a string: any, or one of ``choices``."""
    choices = None if choices is None else tuple(choices)
    return Check(partial(_string, choices=choices), "string",
                 "one of " + " | ".join(choices) if choices else "")


BOOLEAN = Check(_boolean, "boolean")
POINT = Check(_point, "[x, y]")


def _material_name(value, path, materials):
    return _string(value, path, tuple(materials))


MATERIAL = Check(_material_name, "string", "a name under [materials]")


@dataclass(frozen=True)
class Key:
    """A key of a scene table: how its value is read, its unit, its meaning, and its default
    (MISSING: the key is required, unless ``absent`` says what its absence means)."""
    name: str
    check: Check
    unit: str
    doc: str
    default: object
    absent: str = ""


def key(default=MISSING, *, check, unit, doc, absent=""):
    """A dataclass field that is a key of its table: its default, the check that reads it, its unit
    ("-" where it has none) and its meaning, for the loader and the reference alike."""
    return field(default=default, metadata={"key": Key("", check, unit, doc, default, absent)})


def table_keys(cls):
    """The keys of a table read into ``cls``: its key fields in order, a field read from several
    keys (a region: box or polygon) standing for them."""
    out = []
    for f in fields(cls):
        if "keys" in f.metadata:
            out += f.metadata["keys"]
        elif "key" in f.metadata:
            out.append(replace(f.metadata["key"], name=f.name))
    return tuple(out)


def _names(cls):
    return tuple(k.name for k in table_keys(cls))


def _required(cls):
    return [k.name for k in table_keys(cls) if k.default is MISSING and not k.absent]


def _reader(cls, table, path):
    """A function giving a key of ``table`` (a table of ``cls``) read by its check, or the key's
    default when the table does not hold it."""
    keys = {k.name: k for k in table_keys(cls)}

    def read(name, **context):
        if name not in table:
            return keys[name].default
        return keys[name].check(table[name], _join(path, name), **context)
    return read


def _dataclass_table(cls, table, path):
    """Read a table into a frozen dataclass, using the defaults for absent keys; a key without a
    default must be there."""
    _check_keys(table, _names(cls), path)
    required = _required(cls)
    for name in required:
        if name not in table:
            raise ConfigError(f"{path}.{name}: missing; {path} needs {', '.join(required)}")
    read = _reader(cls, table, path)
    return cls(**{name: read(name) for name in table})


def table(cls, read=None):
    """The Check of a table read into ``cls``: by ``read`` where it checks more than its keys."""
    return Check(read or partial(_dataclass_table, cls), "table", keys=table_keys(cls))


# ----------------------------------------------------------------------------- regions

@dataclass(frozen=True)
class Region:
    """A polygon (list of (x, y) vertices, metres) in which lattice sites are filled."""
    polygon: tuple

    @property
    def bounds(self):
        xs = [p[0] for p in self.polygon]
        ys = [p[1] for p in self.polygon]
        return (min(xs), min(ys)), (max(xs), max(ys))


def _box(box, path):
    if not isinstance(box, list) or len(box) != 2:
        raise ConfigError(f"{path}: expected [[x0, y0], [x1, y1]], got {box!r}")
    (x0, y0), (x1, y1) = _point(box[0], f"{path}[0]"), _point(box[1], f"{path}[1]")
    if not (x1 > x0 and y1 > y0):
        raise ConfigError(f"{path}: the second corner must be above and right of the first")
    return Region(((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


def _polygon(poly, path):
    if not isinstance(poly, list) or len(poly) < 3:
        raise ConfigError(f"{path}: expected at least 3 points [[x, y], ...]")
    pts = tuple(_point(p, f"{path}[{k}]") for k, p in enumerate(poly))
    area = 0.5 * sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(pts, pts[1:] + pts[:1]))
    if abs(area) <= 0:
        raise ConfigError(f"{path}: has zero area")
    return Region(pts)


ONE_SHAPE = "give exactly one of box and polygon"
REGION_KEYS = (
    Key("box", Check(_box, "[[x0, y0], [x1, y1]]", "x1 > x0, y1 > y0"), "m",
        "a rectangle: its lower-left and upper-right corners", MISSING, ONE_SHAPE),
    Key("polygon", Check(_polygon, "[[x, y], ...]", ">= 3 vertices, non-zero area"), "m",
        "a polygon: its vertices in order", MISSING, ONE_SHAPE),
)


def region_field():
    """A dataclass field read from a table's box or polygon key (REGION_KEYS)."""
    return field(metadata={"keys": REGION_KEYS})


def _region(table, path):
    """A region is `box = [[x0, y0], [x1, y1]]` or `polygon = [[x, y], ...]`."""
    shapes = [k for k in REGION_KEYS if k.name in table]
    if len(shapes) != 1:
        raise ConfigError(f"{path}: give exactly one of 'box' or 'polygon'")
    return shapes[0].check(table[shapes[0].name], f"{path}.{shapes[0].name}")


def _wall(t, path):
    _check_keys(t, tuple(k.name for k in REGION_KEYS), path)
    return _region(t, path)


def _regions(value, path):
    """Wall regions: [[walls]] or [[gates]]."""
    return tuple(_wall(t, f"{path}[{k}]") for k, t in enumerate(_list_of_tables(value, path)))


def _walls(value, path):
    walls = _regions(value, path)
    if not walls:
        raise ConfigError(f"{path}: a scene needs at least one wall region")
    return walls


REGIONS = Check(_regions, "array of tables", keys=REGION_KEYS)


# ----------------------------------------------------------------------------- presets

# Bundles of the accuracy knobs (SPEC 9), chosen by a scene's top-level ``preset`` or by
# ``--preset``; a knob the scene file sets beside its preset, or the command line sets beside
# ``--preset``, wins over the bundle. Each bundle names its pressure source, so a packing that
# runs with a preset's knobs (PackingConfig.preset) keeps it whatever source the run is given.
PRESETS = {
    # The paper's settings (its section 2(5)): dt_MPS = 5e-5 s, 100 DEM substeps (dt_DEM = 5e-7 s),
    # Koshizuka & Oka's operators (minimum-pressure gradient, radii 2.1 and 3.1 l0, relaxation 0.2).
    # Faithful, not the most accurate here: the gradient and, at this step, the density source
    # (solver.short_step_warning) stir the landslide tank's water before any wave arrives (eta RMS
    # at the gauge 6.1-8.7 mm against 0.3-0.7 mm for balanced: python -m taichi_dem_mps.bench
    # presets). It settles its own pile, with these knobs: from the pile the balanced knobs settle,
    # the relaxed source at this step throws sediment out at up to 6300 m/s in its first two steps
    # (a landslide with --preset paper and packing.preset = "balanced"); the likely cause, not
    # confirmed, is the pile's spacings, settled at re_n 3.1 and read at 2.1.
    "paper": {"solver": {"dt": 5e-5, "courant": 0.0, "pressure_gradient": "minimum", "re_number_density": 2.1,
                         "re_laplacian": 3.1, "relaxation": 0.2, "pressure_tolerance": 1e-4,
                         "pressure_source": "density"},
              "dem": {"substeps": 100}},
    # What the shipped two-fluid and landslide scenes use: dt = 1 ms, the constraint-force gradient
    # with the still-water settings (scenes/still_water.toml: re_n 3.1, relaxation 0.1), the
    # paper's 100 substeps (dt_DEM = 1e-5 s, 115 per single-particle contact time). Balanced and
    # fast settle their piles with these knobs, so both start from one pile (PackingConfig.preset).
    "balanced": {"solver": {"dt": 1e-3, "courant": 0.0, "pressure_gradient": "constraint",
                            "re_number_density": 3.1, "re_laplacian": 3.1, "relaxation": 0.1,
                            "pressure_tolerance": 1e-4, "pressure_source": "density"},
                 "dem": {"substeps": 100}, "packing": {"preset": "balanced"}},
    # A longer step and a looser solve: dt = 1.5 ms, the longest step tried that runs the four
    # landslides through (at 2 ms a splash particle leaves the tank of sediment_fluid_cobbles at
    # 6.8 m/s: --preset fast --dt 2e-3); 40 substeps (dem.suggest_substeps: 39 for 30 DEM steps per
    # contact time); CG to 1e-3. Relaxation 0.3: a longer step leaves still water's bottom pressure
    # further below rho g h and a larger relaxation lifts it back (scenes/still_water.toml over
    # 2-3 s, at 1.5 ms: -2.95 % at 0.1, -2.35 % at 0.2; -2.2 % for balanced).
    "fast": {"solver": {"dt": 1.5e-3, "courant": 0.0, "pressure_gradient": "constraint",
                        "re_number_density": 3.1, "re_laplacian": 3.1, "relaxation": 0.3,
                        "pressure_tolerance": 1e-3, "pressure_source": "density"},
             "dem": {"substeps": 40}, "packing": {"preset": "balanced"}},
    # The best measured pressure scheme (python -m taichi_dem_mps.bench pressure, docs/validation.md):
    # balanced with the mixed source (Tanaka & Masunaga 2010) at relaxation 0.01. Against balanced,
    # still water's bottom-pressure noise falls from 1.7 to 0.7 % of rho g h, the dam-break impact's
    # plateau at P1 from -35 to -24 %, and the paper's 5e-5 s step stays quiet (0.005 m/s against
    # 0.42). No Khayyer-Gotoh correction added to it measured better: with hl the impact comes
    # 4 % later and the plateau stays; cmps, gc and hs raise the noise to 10-29 % of rho g h at
    # this step. It asks for larger corrections than balanced in the landslides: without the
    # correction limiter 2 of 24 members stopped on a particle thrown out of the tank after the
    # first crest; with it all 24 ran, 22 of them with 1-7 corrections shortened (docs/validation.md).
    "accurate": {"solver": {"dt": 1e-3, "courant": 0.0, "pressure_gradient": "constraint",
                            "re_number_density": 3.1, "re_laplacian": 3.1, "relaxation": 0.01,
                            "pressure_tolerance": 1e-4, "pressure_source": "mixed"},
                 "dem": {"substeps": 100}, "packing": {"preset": "balanced"}},
}


def with_preset(data, preset, path="preset"):
    """Scene data with a preset's knobs under its own [solver] and [dem] tables (the file's
    values win)."""
    name = _string(preset, path, tuple(PRESETS))
    return merged({k: dict(v) for k, v in PRESETS[name].items()}, data)


# ----------------------------------------------------------------------------- tables

@dataclass(frozen=True)
class SolverConfig:
    """[solver]: the MPS discretisation and its numerics."""
    l0: float = key(0.01, check=number(positive=True), unit="m",
                    doc="particle spacing: the lattice the scene is filled on (the paper's value)")
    dt: float = key(1e-3, check=number(positive=True), unit="s",
                    doc="time step, or its cap when courant > 0 (the balanced preset's step)")
    # 0: a fixed step, as in the paper's runs.
    courant: float = key(0.0, check=number(minimum=0.0, maximum=1.0), unit="-",
                         doc="if > 0, dt = courant * l0 / u_max, capped by dt; 0: a fixed step")
    # A choice: a particle moves by at most half a spacing in a step, and a closing pair by half
    # its distance (tests/test_extremes.py).
    courant_limit: float = key(0.5, check=number(positive=True, maximum=1.0), unit="-",
                               doc="a fixed step past this Courant number is shortened (or refused, "
                                   "see adapt_dt)")
    adapt_dt: bool = key(True, check=BOOLEAN, unit="-",
                         doc="false: refuse a step past courant_limit instead of shortening it")
    precision: str = key("float64", check=choice(("float32", "float64")), unit="-",
                         doc="floating-point precision of the particle fields and the pressure solve")
    re_number_density: float = key(2.1, check=number(minimum=1.2, maximum=5.0), unit="l0",
                                   doc="kernel radius of the particle number density (Koshizuka & "
                                       "Oka 1996)")
    re_laplacian: float = key(3.1, check=number(minimum=1.2, maximum=5.0), unit="l0",
                              doc="kernel radius of the Laplacian (Koshizuka & Oka 1996); must be >= "
                                  "re_number_density")
    surface_beta: float = key(0.97, check=number(minimum=0.5, maximum=1.0), unit="-",
                              doc="a particle is on the free surface where n* < beta n0 (SPEC 5.3)")
    # Ikeda et al. (2001): water's compressibility makes the PPE strictly diagonally dominant.
    compressibility: float = key(0.45e-9, check=number(minimum=0.0), unit="1/Pa",
                                 doc="compressibility in the PPE (water's, Ikeda et al. 2001)")
    # A standard choice in explicit-collision MPS codes; measured in tests/test_dam_break.py
    # against Martin & Moyce.
    relaxation: float = key(0.2, check=number(positive=True, maximum=1.0), unit="-",
                            doc="relaxation of the PPE source")
    # Measured on the dam break after 150 steps: 1e-4 takes 5 CG iterations from the warm start
    # where 1e-8 takes 25, and the pressures differ by 0.02 % of the peak (3772 Pa).
    pressure_tolerance: float = key(1e-4, check=number(positive=True, maximum=0.1), unit="-",
                                    doc="relative CG residual of the pressure solve (of the "
                                        "SSOR-split system on the CPU, see pressure.py)")
    pressure_solver: str = key("auto", check=choice(("auto", "one_kernel", "kernel_per_phase")),
                               unit="-",
                               doc="one_kernel: the whole CG in one serial kernel (launch-bound CPU "
                                   "runs); kernel_per_phase: parallel kernels (GPU, big systems); "
                                   "auto: by backend and size (solver.py)")
    # A cap, not a target: a solve that stops there ends the run with a report (pressure.py).
    max_pressure_iterations: int = key(2000, check=number(integer=True, minimum=1, maximum=MAX_KERNEL_INT),
                                       unit="-", doc="CG iterations before the solve is reported "
                                                     "as not converged")
    collision_distance: float = key(0.5, check=number(minimum=0.0, maximum=1.0), unit="l0",
                                    doc="particles closer than this collide (Koshizuka's collision "
                                        "model); 0: no collisions")
    collision_restitution: float = key(0.2, check=number(minimum=0.0, maximum=1.0), unit="-",
                                       doc="restitution of a collision (Koshizuka's collision model)")
    # Room to spare: the 2.1 and 3.1 l0 radii hold ~12 and ~29 neighbours on a lattice.
    max_neighbours: int = key(64, check=number(integer=True, minimum=8, maximum=512), unit="-",
                              doc="capacity of a particle's neighbour list")
    # ~10x the fastest flow in the shipped scenes (the dam break's runup jet ~5 m/s, a 1 m fall
    # 4.4 m/s), so only a blow-up reaches it.
    max_speed: float = key(50.0, check=number(positive=True), unit="m/s",
                           doc="a moving particle faster than this stops the run with a report")
    # A limiter, measured (mps.MPSStages.limit_shift, docs/validation.md): at 0.2 l0 the balanced
    # landslides never reach it and the fast ones seldom (1-3 corrections in 5 of 18 runs), and
    # three cobbles land in water at l0 = 0.005 m and dt = 0.5 and 1 ms, which blew up without it;
    # 0.25 l0 let the 1 ms landing blow up (tests/test_extremes.py).
    max_correction_shift: float = key(0.2, check=number(minimum=0.0, maximum=1.0), unit="l0",
                                      doc="a fluid particle's pressure correction moves it at most "
                                          "this far in a step, the rest left to the next steps "
                                          "(counted in summary.json); 0: no limit")
    # The dam break (tests/test_dam_break.py) is measured with "minimum".
    pressure_gradient: str = key("minimum", check=choice(("minimum", "constraint", "cmps")), unit="-",
                                 doc="gradient of the correction step (mps.py): minimum (Koshizuka & "
                                     "Oka 1996), constraint (the number-density constraint force, "
                                     "Suzuki et al. 2007; keeps still water at rest, "
                                     "scenes/still_water.toml) or cmps (the antisymmetric gradient "
                                     "of Khayyer & Gotoh 2008: conserves linear and angular momentum)")
    # Off by default: the shipped scenes were measured without it.
    gradient_correction: bool = key(False, check=BOOLEAN, unit="-",
                                    doc="the corrective matrix of Khayyer & Gotoh (2011) in the "
                                        "minimum gradient, whose pair term becomes p_j - p_i: exact "
                                        "for a linear pressure field on any particle arrangement "
                                        "(mps.py)")
    laplacian: str = key("standard", check=choice(("standard", "hl")), unit="-",
                         doc="Laplacian of the pressure equation (pressure.py): standard (Koshizuka & "
                             "Oka 1996) or hl (the higher-order kernel of Khayyer & Gotoh 2010, "
                             "normalised on the lattice)")
    # The paper's (SPEC 5.4). It feeds on l0/dt (solver.DENSITY_SOURCE_LARGEST_L0_OVER_DT): at
    # l0 = 0.01 m and dt = 5e-5 s it stirs settled still water to 0.29-0.44 m/s RMS in 0.3 s, where
    # the mixed source at relaxation 0.01 holds it at 0.0064 m/s (tests/test_still_water.py).
    pressure_source: str = key("density", check=choice(("density", "mixed", "hs", "hs_ecs")), unit="-",
                               doc="source of the PPE (pressure.py): density, the number-density "
                                   "deviation alone (SPEC 5.4, the paper's); mixed (Tanaka & "
                                   "Masunaga 2010), the velocity divergence of u* plus the deviation "
                                   "weighed by relaxation; hs, the number density's rate of change "
                                   "(Khayyer & Gotoh 2009); hs_ecs, hs with the error-compensating "
                                   "terms of Khayyer & Gotoh (2011). relaxation enters density and "
                                   "mixed only")


def _solver(table, path="solver"):
    cfg = _dataclass_table(SolverConfig, table, path)
    if cfg.gradient_correction and cfg.pressure_gradient != "minimum":
        # The matrix makes a difference form exact; the constraint and cmps forms sum p_i + p_j
        # for their symmetry, which a per-particle matrix would break.
        raise ConfigError(f"{path}.gradient_correction: needs pressure_gradient = \"minimum\" (the "
                          f"difference form it corrects); got \"{cfg.pressure_gradient}\"")
    if cfg.re_laplacian < cfg.re_number_density:
        raise ConfigError(f"{path}.re_laplacian: must be >= re_number_density "
                          f"({cfg.re_number_density}); got {cfg.re_laplacian}")
    return cfg


RHEOLOGIES = ("newtonian", "bingham", "mu_i")

# The mu(I) defaults are Jop, Forterre & Pouliquen (2006)'s glass beads: mu_s = tan 20.9 deg,
# mu_2 = tan 32.76 deg, I0 = 0.279, d = 0.53 mm (their Nature paper's fit to Pouliquen's incline
# flows); a scene of another grain sets its own.
MU_I_DEFAULTS = {"mu_s": 0.382, "mu_2": 0.643, "i0": 0.279, "grain_diameter": 0.53e-3}
# A choice: below its yield a regularised material creeps at about its stress times its depth over
# the cap's dynamic viscosity; at 1 m^2/s a 5 cm layer of sediment (2650 kg/m^3) held at half its
# yield stress creeps at about 2 mm/s (tests/test_rheology.py), where it flows at 0.1-1 m/s above.
VISCOSITY_CAP = 1.0  # m^2/s
RHEOLOGY_KEYS = {"yield_stress": ("bingham",), "mu_s": ("mu_i",), "mu_2": ("mu_i",), "i0": ("mu_i",),
                 "grain_diameter": ("mu_i",), "viscosity_cap": ("bingham", "mu_i")}


@dataclass(frozen=True)
class Material:
    """[materials.NAME]: a material, named by its table."""
    name: str = field(metadata={"not_a_key": "the table's name"})
    density: float = key(check=number(positive=True), unit="kg/m^3", doc="density")
    viscosity: float = key(check=number(minimum=0.0), unit="m^2/s",
                           doc="kinematic viscosity: newtonian, the fluid's; bingham, the plastic "
                               "viscosity above the yield; mu_i, a viscosity added to the granular one")
    phase: str = key(check=choice(("water", "sediment")), unit="-",
                     doc="water: the liquid phase; sediment: the solid phase as a fluid",
                     absent="water for a material named water, else sediment")
    rheology: str = key("newtonian", check=choice(RHEOLOGIES), unit="-",
                        doc="newtonian: a constant viscosity; bingham: a yield stress and the "
                            "plastic viscosity; mu_i: the granular mu(I) law of Jop et al. (2006), "
                            "a pressure-dependent yield (rheology.py)")
    yield_stress: float = key(None, check=number(minimum=0.0), unit="Pa",
                              doc="bingham: the shear stress below which the material does not flow",
                              absent="required with rheology = bingham")
    mu_s: float = key(MU_I_DEFAULTS["mu_s"], check=number(positive=True), unit="-",
                      doc="mu_i: the static friction coefficient, the flow's mu at I -> 0")
    mu_2: float = key(MU_I_DEFAULTS["mu_2"], check=number(positive=True), unit="-",
                      doc="mu_i: the friction coefficient at I -> infinity; > mu_s")
    i0: float = key(MU_I_DEFAULTS["i0"], check=number(positive=True), unit="-",
                    doc="mu_i: the inertial number at which mu is halfway from mu_s to mu_2")
    grain_diameter: float = key(MU_I_DEFAULTS["grain_diameter"], check=number(positive=True), unit="m",
                                doc="mu_i: the grain diameter d in I = gamma_dot d / sqrt(p / rho)")
    viscosity_cap: float = key(VISCOSITY_CAP, check=number(positive=True), unit="m^2/s",
                               doc="bingham and mu_i: the largest effective kinematic viscosity, "
                                   "which the material takes where it does not yield; > viscosity")

    @property
    def newtonian(self):
        return self.rheology == "newtonian"


def _material(name, mat, where):
    _check_keys(mat, _names(Material), where)
    for required in _required(Material):
        if required not in mat:
            raise ConfigError(f"{where}.{required}: missing (density in kg/m^3, "
                              f"viscosity kinematic in m^2/s)")
    # A material called water is the liquid phase unless it says otherwise.
    read = _reader(Material, {"phase": "water" if name == "water" else "sediment", **mat}, where)
    rheology = read("rheology")
    for k, rheologies in RHEOLOGY_KEYS.items():
        if k in mat and rheology not in rheologies:
            raise ConfigError(f"{where}.{k}: only for rheology = {' or '.join(map(repr, rheologies))}; "
                              f"this material's is {rheology!r}")
    if rheology == "bingham" and "yield_stress" not in mat:
        raise ConfigError(f"{where}.yield_stress: missing; a bingham material needs its yield stress (Pa)")
    out = Material(name, **{k: read(k) for k in _names(Material)})
    if out.mu_2 <= out.mu_s:
        raise ConfigError(f"{where}.mu_2: must be > mu_s ({out.mu_s:g}); got {out.mu_2:g}")
    if not out.newtonian and out.viscosity_cap <= out.viscosity:
        raise ConfigError(f"{where}.viscosity_cap: must be > viscosity ({out.viscosity:g} m^2/s); "
                          f"got {out.viscosity_cap:g}")
    return out


def _materials(table, path="materials"):
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{path}: expected at least one material table, e.g. [materials.water]")
    return {name: _material(name, mat, f"{path}.{name}") for name, mat in table.items()}


@dataclass(frozen=True)
class FluidBlock:
    """[[fluids]]: a block of fluid particles on the lattice sites of a region."""
    material: str = key(check=MATERIAL, unit="-", doc="what the block is made of")
    region: Region = region_field()


def _fluid(t, path, materials):
    _check_keys(t, _names(FluidBlock), path)
    if "material" not in t:
        raise ConfigError(f"{path}.material: missing; one of {', '.join(materials)}")
    return FluidBlock(_reader(FluidBlock, t, path)("material", materials=materials), _region(t, path))


def _fluids(value, path, materials):
    return tuple(_fluid(t, f"{path}[{k}]", materials) for k, t in enumerate(_list_of_tables(value, path)))


def _clast_size(value, path):
    n = _number(value, path, integer=True)
    if n < 2:
        raise ConfigError(f"{path}: a rigid body needs at least 2 particles, got {n}")
    return n


CLAST_SIZE = Check(_clast_size, "integer", ">= 2")


def _mask(value, path):
    if not isinstance(value, list) or not value or not all(isinstance(r, str) for r in value):
        raise ConfigError(f"{path}: expected a list of strings of '#' and '.'")
    return tuple(value)


@dataclass(frozen=True)
class Body:
    """[[bodies]]: a rigid clast of MPS particles: a compact cluster of ``particles`` around
    ``centre``, or a hand-drawn ``mask`` (rows of '#' and '.', top row first) whose bottom-left
    cell is ``origin``."""
    material: str = key(check=MATERIAL, unit="-", doc="what the clast is made of")
    particles: int = key(0, check=CLAST_SIZE, unit="-",
                         doc="a compact clast of this many particles around centre",
                         absent="none: a drawn clast (mask)")
    centre: tuple = key(None, check=POINT, unit="m", doc="the compact clast's centre",
                        absent="required with particles")
    mask: tuple = key(None, check=Check(_mask, "array of strings"), unit="l0",
                      doc="a drawn clast: rows of '#' (a particle) and '.' (none), top row first, "
                          "one cell per l0", absent="none: a compact clast (particles)")
    origin: tuple = key(None, check=POINT, unit="m", doc="the centre of the mask's bottom-left cell",
                        absent="required with mask")


def _body(t, path, materials):
    _check_keys(t, _names(Body), path)
    if "material" not in t:
        raise ConfigError(f"{path}.material: missing; one of {', '.join(materials)}")
    read = _reader(Body, t, path)
    mat = read("material", materials=materials)
    if ("particles" in t) == ("mask" in t):
        raise ConfigError(f"{path}: give either 'particles' with 'centre' (a compact clast) or "
                          f"'mask' with 'origin' (a drawn shape)")
    if "particles" in t:
        n = read("particles")
        if "centre" not in t:
            raise ConfigError(f"{path}.centre: missing; the clast's centre [x, y] in metres")
        return Body(mat, particles=n, centre=read("centre"))
    mask = read("mask")
    if "origin" not in t:
        raise ConfigError(f"{path}.origin: missing; the bottom-left cell's centre [x, y]")
    return Body(mat, mask=mask, origin=read("origin"))


def _bodies(value, path, materials):
    return tuple(_body(t, f"{path}[{k}]", materials) for k, t in enumerate(_list_of_tables(value, path)))


@dataclass(frozen=True)
class Clasts:
    """[[fills.clasts]]: ``count`` compact clasts of ``particles`` particles each, of ``material``."""
    particles: int = key(check=CLAST_SIZE, unit="-", doc="particles per clast")
    count: int = key(check=number(integer=True, minimum=1), unit="-", doc="how many such clasts")
    material: str = key(check=MATERIAL, unit="-", doc="what the clasts are made of",
                        absent="the fill's material")


def _clast(c, path, materials, material):
    _check_keys(c, _names(Clasts), path)
    for name in ("particles", "count"):
        if name not in c:
            raise ConfigError(f"{path}.{name}: missing (particles per clast, number of clasts)")
    read = _reader(Clasts, c, path)
    n, count = read("particles"), read("count")
    mat = c.get("material", material)
    if mat is None:
        raise ConfigError(f"{path}.material: missing (the fill has no material to inherit); one of "
                          f"{', '.join(materials)}")
    return Clasts(n, count, MATERIAL(mat, f"{path}.material", materials=materials))


def _clasts(value, path, materials, material):
    return tuple(_clast(c, f"{path}[{k}]", materials, material)
                 for k, c in enumerate(_list_of_tables(value, path)))


@dataclass(frozen=True)
class Fill:
    """[[fills]]: a pile of ``solid_particles`` solid particles in ``region``, filled from the
    lowest lattice sites up (so its top is flat): the clasts first, spread evenly through the pile,
    then sediment fluid of ``material`` in the sites between them. Without a material the clasts
    are stacked from the bottom up and the gaps between them stay empty."""
    region: Region = region_field()
    solid_particles: int = key(check=number(integer=True, minimum=1), unit="-",
                               doc="solid particles in the pile, clasts and sediment fluid together")
    clasts: tuple = key((), check=Check(_clasts, "array of tables", keys=table_keys(Clasts)), unit="-",
                        doc="the clasts in the pile; with a material they hold at most "
                            "solid_particles, without one exactly")
    material: str = key(None, check=MATERIAL, unit="-",
                        doc="the sediment fluid between the clasts, and the clasts' own unless "
                            "they name theirs", absent="none: the gaps stay empty")


def _fill(t, path, materials):
    _check_keys(t, _names(Fill), path)
    if "solid_particles" not in t:
        raise ConfigError(f"{path}.solid_particles: missing; how many solid particles the pile holds")
    read = _reader(Fill, t, path)
    total = read("solid_particles")
    material = read("material", materials=materials)
    clasts = read("clasts", materials=materials, material=material)
    in_clasts = sum(c.particles * c.count for c in clasts)
    if in_clasts > total or (material is None and in_clasts != total):
        raise ConfigError(f"{path}.solid_particles: {total}, but the clasts hold {in_clasts}; with a "
                          f"fill material the clasts may hold at most solid_particles, without one exactly")
    return Fill(_region(t, path), total, clasts, material)


def _fills(value, path, materials):
    return tuple(_fill(t, f"{path}[{k}]", materials) for k, t in enumerate(_list_of_tables(value, path)))


@dataclass(frozen=True)
class PackingConfig:
    """[packing]: the pre-computation that lets a fill settle behind its gates before t = 0
    (SPEC 7)."""
    # A choice: the landslide piles settle in 0.7-1.7 s (packing.settle_time_s in a run's
    # summary.json), and a seeded pile of the cobble mixture reaches 2 s still at 0.037 m/s.
    max_time: float = key(2.0, check=number(positive=True), unit="s",
                          doc="the settling stops here, at rest or not")
    # A choice, not calibrated; the landslide scenes state it (scenes/common/landslide_tank.toml).
    rest_speed: float = key(0.02, check=number(positive=True), unit="m/s",
                            doc="settled once the fill's RMS speed is below this")
    # A choice: a pile starts at rest, so without it the settling would stop at the first step.
    min_time: float = key(0.2, check=number(minimum=0.0), unit="s",
                          doc="never settled before this, so the pile has time to start moving; "
                              "<= max_time")
    # A landslide's wave depends on how its pile fell, so a few seeds give the spread of an outcome.
    seed: int = key(0, check=number(integer=True, minimum=0), unit="-",
                    doc="0: the fill settles as drawn; N > 0: another realisation of the same pile, "
                        "the fill displaced by a tiny seeded offset before it settles "
                        "(packing.jittered_fill)")
    # A dry pile of frictional grains left on the square lattice is a crystal that stands as a
    # vertical wall when its gate goes (scenes/granular_collapse.toml at 1.0 stood for 1.5 s).
    loosen: float = key(1.0, check=number(minimum=1.0, maximum=3.0), unit="-",
                        doc="> 1: before settling, the fill's clasts and grains are spread up and to the "
                            "right by this factor and shifted sideways at random (packing.loosened_fill), "
                            "so they rain into a random packing; 1: they settle as drawn")
    # A square lattice is no equilibrium of the discrete pressure forces at a free surface: from it,
    # still water's top rows slip sideways by up to 2.5 l0 in its first 1.5 s and then stay
    # (scenes/still_water.toml).
    fluid_time: float = key(0.0, check=number(minimum=0.0), unit="s",
                            doc="> 0: the [[fluids]] blocks take part in the packing run for at least "
                                "this long and start from where they came to rest; 0: they start "
                                "from the lattice. <= max_time, and 0 in a scene with [[bodies]]")
    # The fast and balanced presets set "balanced", so they start from one pile and differ only by
    # their numerics: a landslide's first crest moves by 15 % and more with how its pile fell
    # (README, The landslide).
    preset: str = key(None, check=choice(PRESETS), unit="-",
                      doc="the preset (see Presets) whose knobs the packing runs with",
                      absent="none: the run's own knobs")


def _packing(table, path="packing"):
    cfg = _dataclass_table(PackingConfig, table, path)
    for name in ("min_time", "fluid_time"):
        if getattr(cfg, name) > cfg.max_time:
            raise ConfigError(f"{path}.{name}: must be <= max_time ({cfg.max_time}); got {getattr(cfg, name)}")
    return cfg


@dataclass(frozen=True)
class DEMConfig:
    """[dem]: the contacts between solid particles."""
    k_n: float = key(1.0e6, check=number(positive=True), unit="N/m", doc="normal spring (the paper's)")
    k_s: float = key(1.0e5, check=number(minimum=0.0), unit="N/m",
                     doc="tangential spring (the paper's)")
    eta_n: float = key(None, check=number(minimum=0.0), unit="N s/m", doc="normal dashpot",
                       absent="dem.ETA_N, calibrated on the paper's drop test (dem.py)")
    eta_s: float = key(None, check=number(minimum=0.0), unit="N s/m", doc="tangential dashpot",
                       absent="dem.ETA_S, dem.ETA_N k_s / k_n (the paper's ratio; dem.py)")
    # The paper is silent; a common value for gravel.
    mu_f: float = key(0.5, check=number(minimum=0.0), unit="-", doc="Coulomb friction coefficient")
    substeps: int = key(100, check=number(integer=True, minimum=1, maximum=100000), unit="-",
                        doc="DEM steps per MPS step (the paper's: dt_DEM = dt_MPS / 100)")
    cohesion: bool = key(False, check=BOOLEAN, unit="-",
                         doc="bonds between touching particles (the paper's eq. 17; off in its runs)")
    sediment_contacts: bool = key(False, check=BOOLEAN, unit="-",
                                  doc="sediment fluid is a DEM partner too (the uniform DEM-MPS "
                                      "of 2003)")


# ----------------------------------------------------------------------------- outputs

@dataclass(frozen=True)
class FrontOutput:
    """[output.front]: the dam break's surge front against Martin & Moyce. The defaults are the
    shipped dam break's (scenes/dam_break.toml)."""
    origin: float = key(0.0, check=number(), unit="m", doc="x of the back wall's face")
    column_width: float = key(0.25, check=number(positive=True), unit="m",
                              doc="the water column's width, a of Martin & Moyce")


def _x_range(value, path):
    a, b = _point(value, path)
    if b <= a:
        raise ConfigError(f"{path}: expected [x_min, x_max] with x_max > x_min")
    return (a, b)


@dataclass(frozen=True)
class BottomPressureOutput:
    """[output.bottom_pressure]: the pressure on the tank's bottom against rho g h. The defaults
    are a choice: the floor of a 1 m tank (scenes/dam_break.toml's) under water 0.3 m deep
    (scenes/still_water.toml's)."""
    x: tuple = key((0.0, 1.0), check=Check(_x_range, "[x_min, x_max]", "x_max > x_min"), unit="m",
                   doc="x range of the bottom wall particles averaged")
    depth: float = key(0.3, check=number(positive=True), unit="m",
                       doc="still-water depth h of rho g h")


@dataclass(frozen=True)
class ReboundOutput:
    """[output.rebounds]: a body's bounces and their restitution."""
    body: int = key(0, check=number(integer=True, minimum=0), unit="-",
                    doc="which of the [[bodies]] to measure, counted from 0; < their number")


@dataclass(frozen=True)
class GaugeOutput:
    """[output.gauges]: wave gauges, the surface elevation eta over time."""
    x: tuple = key(check=Check(_number_list, "array of floats", "non-empty"), unit="m",
                   doc="gauge positions")
    level: float = key(check=number(), unit="m", doc="still-water level: eta = surface - level")
    # 4 l0 at the default l0: a half-width of 2 l0, a multiple of the lattice spacing, over which
    # the gauge's tent kernel sums to exactly 1 (diagnostics.py).
    width: float = key(0.04, check=number(positive=True), unit="m",
                       doc="the water column a gauge averages over")


@dataclass(frozen=True)
class SlideOutput:
    """[output.slide]: the slide's front and how much of it has entered the water."""
    level: float = key(check=number(), unit="m",
                       doc="still-water level: a solid particle below it has entered the water")
    # Below 90 degrees, where the bed would be a wall.
    slope: float = key(check=number(positive=True, maximum=89.0), unit="degrees",
                       doc="slope angle of the bed the slide runs down, toe at x = 0, y = 0")


@dataclass(frozen=True)
class CollapseOutput:
    """[output.collapse]: a dry granular column's collapse along the floor: its runout, its
    height and when it stops (references.collapse_scores). The column is the solid particles as
    they stand at t = 0 (settled behind the gate): L0 its width from ``origin``, H0 its height above
    ``floor``."""
    origin: float = key(0.0, check=number(), unit="m", doc="x of the back wall's face, where the column stands")
    floor: float = key(0.0, check=number(), unit="m", doc="y of the floor's face")


@dataclass(frozen=True)
class CurrentOutput:
    """[output.current]: the front of a heavy current along the floor (a lock exchange): the
    foremost particle of ``material``, against the theory's front speed (references.lock_exchange_scores)."""
    material: str = key(check=choice(), unit="-", doc="the heavy fluid: a name under [materials]")
    depth: float = key(check=number(positive=True), unit="m", doc="the channel's depth H (both fluids')")
    # A choice: the first and last stretches of a lock-exchange front are not its constant-speed
    # phase (the start accelerates from rest; the far wall's reflection ends it).
    fit: tuple = key(check=Check(_x_range, "[x_min, x_max]", "x_max > x_min"), unit="m",
                     doc="the stretch of the front's travel, from the gate's face, over which its speed is fitted")


def _indices(value, path):
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: expected a non-empty array of integers")
    return tuple(_number(x, f"{path}[{k}]", integer=True, minimum=0) for k, x in enumerate(value))


@dataclass(frozen=True)
class SettlingOutput:
    """[output.settling]: the descent of clasts through still water, against a drag law's terminal
    speed (references.terminal_speed)."""
    bodies: tuple = key(check=Check(_indices, "array of integers", "non-empty, each < the number of [[bodies]]"),
                        unit="-", doc="which of the [[bodies]] to follow, counted from 0")
    # Like an experiment's two marks on the column: the speed is the distance between them over
    # the time the clast takes to cross it.
    window: tuple = key(check=Check(_x_range, "[y_low, y_high]", "y_high > y_low"), unit="m",
                        doc="the heights between which the descent speed is timed")


def _series_name(value, path):
    name = _string(value, path)
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
        raise ConfigError(f"{path}: {name!r} cannot name a CSV column: a letter, then letters, digits or _")
    return name


def _segment(value, path):
    if not isinstance(value, list) or len(value) != 2:
        raise ConfigError(f"{path}: expected a segment [[x0, y0], [x1, y1]] in metres, got {value!r}")
    a, b = _point(value[0], f"{path}[0]"), _point(value[1], f"{path}[1]")
    if a == b:
        raise ConfigError(f"{path}: its two ends are the same point {list(a)}")
    return (a, b)


SEGMENT = Check(_segment, "[[x0, y0], [x1, y1]]", "two distinct points, along a wall's face")
SERIES_NAME = Check(_series_name, "string", "a letter, then letters, digits or _; unique in its list")


@dataclass(frozen=True)
class ProbeOutput:
    """[[output.probes]]: a pressure probe, at a point in the fluid or along a stretch of wall
    (diagnostics.Probes says how each reads)."""
    name: str = key(check=SERIES_NAME, unit="-", doc="its column in probes.csv: p_<name>")
    at: tuple = key(None, check=POINT, unit="m", doc="a point: the kernel-weighted pressure of the "
                    "fluid particles within 2 l0 of it", absent="none: give segment")
    segment: tuple = key(None, check=SEGMENT, unit="m", doc="a stretch of a wall's face: the mean "
                         "pressure of the wall particles along it", absent="none: give at")


@dataclass(frozen=True)
class ForceOutput:
    """[[output.forces]]: the force of the fluid on a stretch of wall, per metre of width."""
    name: str = key(check=SERIES_NAME, unit="-", doc="its columns in forces.csv: Fx_<name>, Fy_<name>")
    segment: tuple = key(check=SEGMENT, unit="m", doc="a stretch of a wall's face")


def _named_tables(cls, value, path):
    items = tuple(_dataclass_table(cls, t, f"{path}[{k}]") for k, t in enumerate(_list_of_tables(value, path)))
    names = [item.name for item in items]
    for k, name in enumerate(names):
        if name in names[:k]:
            raise ConfigError(f"{path}[{k}].name: {name!r} is already the name of {path}[{names.index(name)}]")
    return items


def _probes(value, path):
    probes = _named_tables(ProbeOutput, value, path)
    for k, probe in enumerate(probes):
        if (probe.at is None) == (probe.segment is None):
            raise ConfigError(f"{path}[{k}]: give at (a point) or segment (a stretch of wall), one of the two")
    return probes


@dataclass(frozen=True)
class ImpactOutput:
    """[output.impact]: one probe's pressure against Buchner's (2002) dam-break impact on a wall
    (scenes/dam_break_impact.toml), as p / (rho g H) against t sqrt(g / H)."""
    probe: str = key(check=choice(), unit="-", doc="the name of one of [[output.probes]]")
    column_height: float = key(check=number(positive=True), unit="m", doc="the water column's height H")
    force: str = key(None, check=choice(), unit="-", doc="the name of one of [[output.forces]], on the "
                     "struck wall: its first rise is the surge's arrival", absent="none: no arrival time")


def _times(value, path):
    return tuple(sorted(_number_list(value, path, minimum=0.0)))


@dataclass(frozen=True)
class OutputConfig:
    """[output]: what a run records besides its particles."""
    # A choice, not calibrated: 100 samples per simulated second.
    interval: float = key(0.01, check=number(positive=True), unit="s", doc="time between recorded samples")
    front: FrontOutput = key(None, check=table(FrontOutput), unit="-", doc="record the surge front against Martin & Moyce",
                             absent="none: not recorded")
    bottom_pressure: BottomPressureOutput = key(None, check=table(BottomPressureOutput), unit="-",
                                                doc="record the bottom pressure against rho g h", absent="none: not recorded")
    rebounds: ReboundOutput = key(None, check=table(ReboundOutput), unit="-",
                                  doc="record a body's bounces", absent="none: not recorded")
    gauges: GaugeOutput = key(None, check=table(GaugeOutput), unit="-", doc="record wave gauges",
                              absent="none: not recorded")
    slide: SlideOutput = key(None, check=table(SlideOutput), unit="-", doc="record the slide",
                             absent="none: not recorded")
    collapse: CollapseOutput = key(None, check=table(CollapseOutput), unit="-",
                                   doc="record a dry column's collapse", absent="none: not recorded")
    current: CurrentOutput = key(None, check=table(CurrentOutput), unit="-",
                                 doc="record a heavy current's front", absent="none: not recorded")
    settling: SettlingOutput = key(None, check=table(SettlingOutput), unit="-",
                                   doc="record clasts settling in water", absent="none: not recorded")
    probes: tuple = key((), check=Check(_probes, "array of tables", keys=table_keys(ProbeOutput)), unit="-",
                        doc="pressure probes, written to probes.csv", absent="none")
    forces: tuple = key((), check=Check(partial(_named_tables, ForceOutput), "array of tables",
                                        keys=table_keys(ForceOutput)), unit="-",
                        doc="wall forces per metre of width, written to forces.csv", absent="none")
    impact: ImpactOutput = key(None, check=table(ImpactOutput), unit="-",
                               doc="score a probe against Buchner's wall impact", absent="none: not scored")
    snapshots: tuple = key((), check=Check(_times, "array of floats", ">= 0, non-empty"), unit="s",
                           doc="times at which a PNG of the scene is written")
    checkpoint_interval: float = key(None, check=number(positive=True), unit="s",
                                     doc="simulated time between checkpoints", absent="none: no checkpoints")


# ----------------------------------------------------------------------------- the scene

@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """The scene file's top level."""
    name: str = key(check=choice(), unit="-", doc="the scene's name: its output folder's")
    description: str = key("", check=choice(), unit="-", doc="what the scene shows")
    duration: float = key(check=number(positive=True), unit="s", doc="simulated time")
    gravity: tuple = key((0.0, -9.81), check=POINT, unit="m/s^2", doc="gravity vector")
    solver: SolverConfig = key(SolverConfig(), check=table(SolverConfig, _solver), unit="-",
                               doc="the MPS numerics")
    materials: dict = key(check=Check(_materials, "tables by name", keys=table_keys(Material)), unit="-",
                          doc="the materials, one table each: [materials.water], [materials.sediment]")
    walls: tuple = key(check=Check(_walls, "array of tables", keys=REGION_KEYS), unit="-",
                       doc="wall regions, at least one: the tank is the box they span")
    fluids: tuple = key((), check=Check(_fluids, "array of tables", keys=table_keys(FluidBlock)), unit="-",
                        doc="fluid blocks")
    output: OutputConfig = key(OutputConfig(), check=table(OutputConfig), unit="-", doc="what is recorded")
    bodies: tuple = key((), check=Check(_bodies, "array of tables", keys=table_keys(Body)), unit="-",
                        doc="rigid clasts")
    dem: DEMConfig = key(DEMConfig(), check=table(DEMConfig), unit="-", doc="the DEM contacts")
    gates: tuple = key((), check=REGIONS, unit="-",
                       doc="wall regions that stand during packing and are removed at t = 0")
    fills: tuple = key((), check=Check(_fills, "array of tables", keys=table_keys(Fill)), unit="-",
                       doc="piles settled behind the gates before t = 0")
    packing: PackingConfig = key(PackingConfig(), check=table(PackingConfig, _packing), unit="-",
                                 doc="how the fills settle")
    source: str = field(default="", metadata={"not_a_key": "the file the scene was read from"})
    preset: str = key(None, check=choice(PRESETS), unit="-",
                      doc="a bundle of the accuracy knobs (see Presets); a knob the file sets wins",
                      absent="none: the knobs' own defaults")

    def with_solver(self, **changes):
        return replace(self, solver=replace(self.solver, **changes))


TOP_KEYS = _names(SceneConfig)
# Read before the scene's own keys (read_scene_data), so not one of TOP_KEYS.
BASE = Key("base", choice(), "-", "a scene file this one builds on, relative to it, without the "
           ".toml: its tables are read first and this file's laid on them", MISSING, "none")


def scene_from_dict(data, source=""):
    _check_keys(data, TOP_KEYS, "")
    if "preset" in data:
        data = with_preset(data, data["preset"])
    required = _required(SceneConfig)
    for name in required:
        if name not in data:
            raise ConfigError(f"{name}: missing; a scene needs {', '.join(required[:-1])} and {required[-1]}")
    read = _reader(SceneConfig, data, "")
    values = {name: read(name) for name in ("name", "description", "duration", "gravity", "solver",
                                            "materials", "walls")}
    in_materials = partial(read, materials=values["materials"])
    values.update(fluids=in_materials("fluids"), output=read("output"), bodies=in_materials("bodies"),
                  dem=read("dem"), gates=read("gates"), fills=in_materials("fills"), packing=read("packing"))
    scene = SceneConfig(**values, source=source, preset=read("preset"))
    if scene.packing.fluid_time > 0 and scene.bodies:
        # a free body would move in the settling water and then be put back where it was drawn
        raise ConfigError(f"packing.fluid_time: must be 0 in a scene with [[bodies]] ({len(scene.bodies)} "
                          f"here); got {scene.packing.fluid_time}")
    _check_geometry(scene)
    check_run_size(scene)
    impact, names = scene.output.impact, [p.name for p in scene.output.probes]
    if impact is not None and impact.probe not in names:
        raise ConfigError(f"output.impact.probe: {impact.probe!r} is not one of [[output.probes]] "
                          f"({', '.join(names) or 'the scene has none'})")
    forces = [f.name for f in scene.output.forces]
    if impact is not None and impact.force is not None and impact.force not in forces:
        raise ConfigError(f"output.impact.force: {impact.force!r} is not one of [[output.forces]] "
                          f"({', '.join(forces) or 'the scene has none'})")
    if scene.output.rebounds is not None and scene.output.rebounds.body >= len(scene.bodies):
        raise ConfigError(f"output.rebounds.body: the scene has {len(scene.bodies)} bodies, "
                          f"got {scene.output.rebounds.body}")
    current = scene.output.current
    if current is not None and current.material not in scene.materials:
        raise ConfigError(f"output.current.material: {current.material!r} is not one of [materials] "
                          f"({', '.join(scene.materials)})")
    settling = scene.output.settling
    if settling is not None and max(settling.bodies) >= len(scene.bodies):
        raise ConfigError(f"output.settling.bodies: the scene has {len(scene.bodies)} bodies, "
                          f"got {max(settling.bodies)}")
    if settling is not None and not any(m.phase == "water" for m in scene.materials.values()):
        raise ConfigError("output.settling: the clasts settle in water, and the scene has no material "
                          "of phase water")
    return scene


def _check_geometry(scene):
    (wx0, wy0), (wx1, wy1) = tank_bounds(scene)
    blocks = [(f"fluids[{k}]", b.region) for k, b in enumerate(scene.fluids)]
    blocks += [(f"fills[{k}]", f.region) for k, f in enumerate(scene.fills)]
    blocks += [(f"gates[{k}]", g) for k, g in enumerate(scene.gates)]
    for path, region in blocks:
        (x0, y0), (x1, y1) = region.bounds
        if x0 < wx0 or x1 > wx1 or y0 < wy0:
            raise ConfigError(f"{path}: block [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] m lies "
                              f"outside the tank [{wx0:g}, {wx1:g}] x [{wy0:g}, ...] m")
    points = [(f"bodies[{k}].{'centre' if b.particles else 'origin'}", b.centre if b.particles else b.origin)
              for k, b in enumerate(scene.bodies)]
    for k, probe in enumerate(scene.output.probes):
        points += [(f"output.probes[{k}].at", probe.at)] if probe.at else \
                  [(f"output.probes[{k}].segment[{e}]", end) for e, end in enumerate(probe.segment)]
    points += [(f"output.forces[{k}].segment[{e}]", end) for k, force in enumerate(scene.output.forces)
               for e, end in enumerate(force.segment)]
    for path, (x, y) in points:
        if not (wx0 <= x <= wx1 and wy0 <= y <= wy1):
            raise ConfigError(f"{path}: [{x:g}, {y:g}] m lies outside the tank "
                              f"[{wx0:g}, {wx1:g}] x [{wy0:g}, {wy1:g}] m")


def check_run_size(scene):
    """Refuse a scene whose memory or output schedule no run here could hold (checked again
    after command-line overrides). Returns a warning (None if there is none to give) for a run
    that would take more than half the memory available."""
    tank = tank_bounds(scene)
    (wx0, wy0), (wx1, wy1) = tank
    l0 = scene.solver.l0
    sites = (wx1 - wx0) / l0 * ((wy1 - wy0) / l0)  # a float: inf rather than a huge integer
    for k, body in enumerate(scene.bodies):
        if body.particles > sites:
            raise ConfigError(f"bodies[{k}].particles: {body.particles} particles do not fit in the "
                              f"tank's {sites:.0f} lattice sites")
    out = scene.output
    for key, interval in (("output.interval", out.interval),
                          ("output.checkpoint_interval", out.checkpoint_interval)):
        if interval is not None and scene.duration / interval > MAX_RECORDS:
            raise ConfigError(f"{key}: {interval:g} s over duration = {scene.duration:g} s makes "
                              f"{scene.duration / interval:.3g} records, more than {MAX_RECORDS:,}")
    return check_memory(scene, tank)


def check_memory(scene, tank):
    """Refuse a run whose memory estimate is above what the machine has available, naming both
    and a spacing that fits; a warning (or None) above half of it."""
    limit = memory.available_bytes()
    if limit is None:  # neither /proc/meminfo nor sysconf: nothing to compare with
        return None
    need = memory.estimate(scene, tank)
    l0 = scene.solver.l0
    said = (f"solver.l0 = {l0:g} m: the run needs about {need.bytes / 1e9:.1f} GB of memory "
            f"({need.particles:,.0f} particles), {{}} the {limit / 1e9:.1f} GB available")
    if need.bytes > limit:
        fits = memory.fitting_spacing(scene, tank, limit)
        hint = f"choose a coarser --l0 ({fits:.2g} m fits)" if fits else "choose a coarser --l0"
        raise ConfigError(f"{said.format('more than')}; {hint}")
    if need.bytes > limit / 2:
        return (f"warning: {said.format('more than half of')}; close other programs, or choose a "
                f"coarser --l0")
    return None


def tank_bounds(scene):
    """The box spanned by the wall regions: the tank, outside which nothing may start."""
    lows, highs = zip(*(w.bounds for w in scene.walls))
    return (min(p[0] for p in lows), min(p[1] for p in lows)), \
           (max(p[0] for p in highs), max(p[1] for p in highs))


def resolve_scene_path(name_or_path):
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"scene file {path} does not exist")
        return path
    candidate = SCENES_DIR / f"{name_or_path}.toml"
    if not candidate.is_file():
        known = sorted(p.stem for p in SCENES_DIR.glob("*.toml"))
        raise ConfigError(f"unknown scene {name_or_path!r}{_suggest(str(name_or_path), known)}; "
                          f"known scenes: {', '.join(known)}, or give a path to a .toml file")
    return candidate


def read_toml(path):
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot be read ({err.strerror})") from None


def merged(base, over):
    """``over`` laid on ``base``: tables merge key by key, anything else is replaced."""
    out = dict(base)
    for key, value in over.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def read_scene_data(path, seen=()):
    """A scene file's table, with its ``base`` (a scene file it builds on, relative to it, without
    the .toml) read first and overlaid: scenes that share a tank say so once."""
    data = read_toml(path)
    if "base" not in data:
        return data
    base = _string(data.pop("base"), f"{path}: base")
    base_path = (path.parent / base).with_suffix(".toml")
    if base_path.resolve() in seen:
        raise ConfigError(f"{path}: base: {base!r} includes itself")
    if not base_path.is_file():
        raise ConfigError(f"{path}: base: no scene file {base_path}")
    return merged(read_scene_data(base_path, seen + (path.resolve(),)), data)


def setting(text):
    """The table {a: {b: value}} a ``--set a.b=VALUE`` stands for: VALUE is read as a TOML value
    (0.5, true, [1, 2], "text"), or as a string where it is none (--set materials.sediment.rheology=mu_i)."""
    name, eq, value = text.partition("=")
    path = name.strip().split(".")
    if not eq or not all(path):
        raise ConfigError(f"--set {text}: expected KEY=VALUE with KEY a dotted path, e.g. "
                          f"materials.sediment.rheology=mu_i")
    try:
        value = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        value = value.strip()
    for key in reversed(path):
        value = {key: value}
    return value


def load_scene(name_or_path, preset=None, settings=()):
    """The scene, with ``preset`` (a name in PRESETS, the command line's --preset) replacing the
    file's own knobs of that preset, then each of ``settings`` (--set KEY=VALUE) laid on it."""
    path = resolve_scene_path(name_or_path)
    data = read_scene_data(path)
    if preset is not None:
        _string(preset, "--preset", tuple(PRESETS))
        data = merged(data, {"preset": preset, **PRESETS[preset]})
    for text in settings:
        data = merged(data, setting(text))
    return scene_from_dict(data, source=str(path))
