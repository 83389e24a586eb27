"""Scene files (TOML) read into typed, validated configuration objects.

Everything a user can get wrong is caught here, at the edge, with one message that names the key
path and what is allowed; the physics never sees text.
"""

import difflib
import math
import sys
from dataclasses import MISSING, dataclass, fields, replace
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"


class ConfigError(ValueError):
    """A scene the program cannot run; the message names the key and what is allowed."""


# Sizes no run can reach, refused when the scene is read, before anything is allocated.
MAX_LATTICE_SITES = 50_000_000  # sites in the tank's box: ~1.6 GB for their coordinates and masks
MAX_RECORDS = 1_000_000  # samples, frames or checkpoints in one run (a 1 s dam break takes 200)
MAX_KERNEL_INT = 2 ** 31 - 1  # counts handed to Taichi kernels, which take 32-bit integers


# ----------------------------------------------------------------------------- typed objects

@dataclass(frozen=True)
class SolverConfig:
    l0: float = 0.01  # particle spacing (m); the paper's value
    dt: float = 1e-3  # time step (s), or its cap when courant is set
    courant: float = 0.0  # if > 0, dt = courant * l0 / u_max, capped by dt
    courant_limit: float = 0.5  # a fixed step past this Courant number is reduced (or refused)
    adapt_dt: bool = True  # False: refuse a step past courant_limit instead of reducing it
    precision: str = "float64"
    re_number_density: float = 2.1  # x l0, Koshizuka & Oka (1996)
    re_laplacian: float = 3.1  # x l0, Koshizuka & Oka (1996)
    surface_beta: float = 0.97  # free surface where n* < beta n0 (SPEC 5.3)
    # Ikeda et al. (2001): water's compressibility 0.45e-9 1/Pa makes the PPE strictly dominant.
    compressibility: float = 0.45e-9
    # Relaxation of the PPE source, a standard choice in explicit-collision MPS codes; measured in
    # tests/test_dam_break.py against Martin & Moyce.
    relaxation: float = 0.2
    # Relative CG residual (of the SSOR-split system on the CPU, see pressure.py). Measured on the
    # dam break after 150 steps: 1e-4 takes 5 iterations from the warm start where 1e-8 takes 25,
    # and the pressures differ by 0.02 % of the peak (3772 Pa).
    pressure_tolerance: float = 1e-4
    # "one_kernel": whole CG in one serial kernel (launch-bound CPU runs); "kernel_per_phase":
    # parallel kernels (GPU, big systems); "auto" picks by backend and size (solver.py).
    pressure_solver: str = "auto"
    max_pressure_iterations: int = 2000
    collision_distance: float = 0.5  # x l0, Koshizuka's collision model
    collision_restitution: float = 0.2  # Koshizuka's collision model
    max_neighbours: int = 64  # list capacity; 2.1/3.1 l0 radii hold ~12/29 on a lattice
    # Blow-up watch: a moving particle faster than this stops the run with a report. 50 m/s is
    # ~10x the fastest flow in the shipped scenes (dam-break runup jet ~5 m/s, a 1 m fall 4.4 m/s).
    max_speed: float = 50.0
    # Pressure gradient of the correction step (mps.py): "minimum" (Koshizuka & Oka 1996) or
    # "constraint" (the number-density constraint force, Suzuki et al. 2007; keeps still water
    # at rest, see scenes/still_water.toml). The dam break was measured with "minimum".
    pressure_gradient: str = "minimum"
    # Source of the pressure Poisson equation (pressure.py): "density", the number-density
    # deviation alone (SPEC 5.4, the paper's), or "mixed" (Tanaka & Masunaga 2010): the velocity
    # divergence of u* plus the deviation weighed by ``relaxation``. The density source feeds on
    # l0/dt (solver.DENSITY_SOURCE_LARGEST_L0_OVER_DT): still water from its lattice at
    # l0 = 0.01 m and dt = 5e-5 s (constraint gradient, re_n 3.1, relaxation 0.1) stirs to
    # 0.42 m/s RMS in 0.5 s where at 1 ms it stays at 0.012; mixed, at relaxation 0.01, it stays
    # at 0.016 (from the settled water: 0.0064 m/s after 0.3 s, tests/test_still_water.py).
    pressure_source: str = "density"


@dataclass(frozen=True)
class Material:
    name: str
    density: float  # kg/m^3
    viscosity: float  # kinematic, m^2/s
    phase: str  # "water" (liquid phase) or "sediment" (the solid phase as a fluid)


@dataclass(frozen=True)
class Region:
    """A polygon (list of (x, y) vertices, metres) in which lattice sites are filled."""
    polygon: tuple

    @property
    def bounds(self):
        xs = [p[0] for p in self.polygon]
        ys = [p[1] for p in self.polygon]
        return (min(xs), min(ys)), (max(xs), max(ys))


@dataclass(frozen=True)
class FluidBlock:
    material: str
    region: Region


@dataclass(frozen=True)
class Body:
    """A rigid clast of MPS particles: a compact cluster of ``particles`` around ``centre``, or a
    hand-drawn ``mask`` (rows of '#' and '.', top row first) whose bottom-left cell is ``origin``."""
    material: str
    particles: int = 0
    centre: tuple = None
    mask: tuple = None
    origin: tuple = None


@dataclass(frozen=True)
class Clasts:
    """``count`` compact clasts of ``particles`` particles each, of ``material``."""
    particles: int
    count: int
    material: str


@dataclass(frozen=True)
class Fill:
    """A pile of ``solid_particles`` solid particles in ``region``, filled from the lowest lattice
    sites up (so its top is flat): the clasts first, spread evenly through the pile, then sediment
    fluid of ``material`` in the sites between them. Without a material the clasts are stacked
    from the bottom up and the gaps between them stay empty."""
    region: Region
    solid_particles: int
    clasts: tuple = ()
    material: str = None


@dataclass(frozen=True)
class PackingConfig:
    """The pre-computation that lets a fill settle behind its gates before t = 0 (SPEC 7)."""
    # s; a choice: at 0bc16c3 the landslide piles settled in 0.7-1.7 s (summary.json's
    # packing.settle_time_s), and one seeded pile of the cobble mixture ran to it (0.037 m/s)
    max_time: float = 2.0
    rest_speed: float = 0.02  # m/s; settled once the fill's RMS speed is below this
    min_time: float = 0.2  # s; never stop before the pile has had time to start moving
    # 0: the fill settles as drawn. N > 0: another realisation of the same pile, from the fill
    # displaced by a tiny seeded offset before it settles (packing.jittered_fill). A landslide's
    # wave depends on how its pile fell, so a few seeds give the spread of an outcome.
    seed: int = 0
    # s; > 0: the [[fluids]] blocks take part in the packing run for at least this long and start
    # from where they came to rest. A square lattice is no equilibrium of the discrete pressure
    # forces at a free surface: from it, still water's top rows slip sideways by up to 2.5 l0 in
    # its first 1.5 s and then stay (scenes/still_water.toml). 0: they start from the lattice.
    fluid_time: float = 0.0
    # The preset (PRESETS) whose knobs the packing runs with; None: the run's own. The fast and
    # balanced presets set "balanced", so they start from one pile and differ only by their
    # numerics: with a pile of its own, a landslide's first crest moved by 15 % and more with how
    # the pile fell (README, The landslide). The paper preset settles its own (see PRESETS).
    preset: str = None


@dataclass(frozen=True)
class DEMConfig:
    k_n: float = 1.0e6  # N/m, the paper
    k_s: float = 1.0e5  # N/m, the paper
    eta_n: float = None  # Ns/m; None: dem.ETA_N (calibrated: see dem.py)
    eta_s: float = None  # Ns/m; None: dem.ETA_S
    mu_f: float = 0.5  # Coulomb friction; the paper is silent, a common value for gravel
    substeps: int = 100  # the paper: dt_DEM = dt_MPS / 100
    cohesion: bool = False  # paper eq. 17; off in the paper's runs
    sediment_contacts: bool = False  # sediment fluid also a DEM partner (uniform DEM-MPS, 2003)


@dataclass(frozen=True)
class FrontOutput:
    origin: float = 0.0  # x of the back wall's face (m)
    column_width: float = 0.25  # a of Martin & Moyce (m)


@dataclass(frozen=True)
class BottomPressureOutput:
    x: tuple = (0.0, 1.0)  # x range of bottom wall particles averaged (m)
    depth: float = 0.3  # still-water depth for rho g h (m)


@dataclass(frozen=True)
class ReboundOutput:
    body: int = 0  # which body's bounces to measure


@dataclass(frozen=True)
class GaugeOutput:
    x: tuple  # gauge positions (m)
    level: float  # still-water level (m): eta = surface - level
    width: float = 0.04  # m: the water column a gauge averages over (4 l0 at the default l0)


@dataclass(frozen=True)
class SlideOutput:
    level: float  # still-water level (m): a solid particle below it has entered the water
    slope: float  # slope angle (degrees) of the bed the slide runs down, toe at x = 0, y = 0


@dataclass(frozen=True)
class OutputConfig:
    interval: float = 0.01  # s between recorded samples
    front: FrontOutput = None
    bottom_pressure: BottomPressureOutput = None
    rebounds: ReboundOutput = None
    gauges: GaugeOutput = None
    slide: SlideOutput = None
    snapshots: tuple = ()  # s: times at which a PNG of the scene is written
    checkpoint_interval: float = None  # s of simulated time between checkpoints; None: none


@dataclass(frozen=True)
class SceneConfig:
    name: str
    description: str
    duration: float
    gravity: tuple
    solver: SolverConfig
    materials: dict
    walls: tuple
    fluids: tuple
    output: OutputConfig
    bodies: tuple = ()
    dem: DEMConfig = DEMConfig()
    gates: tuple = ()  # wall Regions that stand during packing and are removed at t = 0
    fills: tuple = ()
    packing: PackingConfig = PackingConfig()
    source: str = ""
    preset: str = None  # the preset the knobs came from (PRESETS), if any

    def with_solver(self, **changes):
        return replace(self, solver=replace(self.solver, **changes))


# ----------------------------------------------------------------------------- presets

# Bundles of the accuracy knobs (SPEC 9), chosen by a scene's top-level ``preset`` or by
# ``--preset``; a knob the scene file sets beside its preset, or the command line sets beside
# ``--preset``, wins over the bundle. Each bundle names its pressure source, so a packing that
# runs with a preset's knobs (PackingConfig.preset) keeps it whatever source the run is given.
PRESETS = {
    # The paper's settings (its section 2(5)): dt_MPS = 5e-5 s, 100 DEM substeps (dt_DEM = 5e-7 s),
    # Koshizuka & Oka's operators (minimum-pressure gradient, radii 2.1 and 3.1 l0, relaxation 0.2).
    # Faithful, not the most accurate here: it stirs the landslide tank's water (eta RMS 6.1-8.7 mm
    # at the gauge before any wave at 0bc16c3, against 0.3-0.7 mm for balanced; bench presets),
    # the gradient and, at this step, the density source too (solver.short_step_warning).
    # Its packing runs with these knobs: from the pile the balanced knobs settle,
    # the relaxed source at dt = 5e-5 s threw sediment out at 72-6300 m/s in its first two steps
    # (at 3106570; not looked into: likely the pile's spacings, settled at re_n 3.1, read at 2.1).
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
    # A longer step and a looser solve: dt = 1.5 ms, 40 substeps (dem.suggest_substeps: 39 for 30
    # DEM steps per contact time), CG to 1e-3. At 2 ms a splash particle left the landslide tank
    # at 6.8 m/s (sediment_fluid_cobbles, t = 0.89 s); 1.5 ms runs the landslides through. Still
    # water's bottom pressure (2-3 s) reads -4.5 % at relaxation 0.1 with a 2 ms step (-2.2 % at
    # 1 ms), -2.75 % at 0.2 and -1.8 % at 0.3; at 1.5 ms -2.95 % at 0.1 and -2.35 % at 0.2:
    # hence 0.3.
    "fast": {"solver": {"dt": 1.5e-3, "courant": 0.0, "pressure_gradient": "constraint",
                        "re_number_density": 3.1, "re_laplacian": 3.1, "relaxation": 0.3,
                        "pressure_tolerance": 1e-3, "pressure_source": "density"},
             "dem": {"substeps": 40}, "packing": {"preset": "balanced"}},
}


def with_preset(data, preset, path="preset"):
    """Scene data with a preset's knobs under its own [solver] and [dem] tables (the file's
    values win)."""
    name = _string(preset, path, tuple(PRESETS))
    return merged({k: dict(v) for k, v in PRESETS[name].items()}, data)


# ----------------------------------------------------------------------------- validation

def _suggest(key, allowed):
    close = difflib.get_close_matches(key, allowed, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _check_keys(table, allowed, path):
    if not isinstance(table, dict):
        raise ConfigError(f"{path or 'scene'}: expected a table, got {type(table).__name__}")
    for key in table:
        if key not in allowed:
            where = f"{path}.{key}" if path else key
            raise ConfigError(f"{where}: unknown key{_suggest(key, allowed)}; allowed: "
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


def _point(value, path):
    if not isinstance(value, list) or len(value) != 2:
        raise ConfigError(f"{path}: expected a point [x, y] in metres, got {value!r}")
    return (_number(value[0], f"{path}[0]"), _number(value[1], f"{path}[1]"))


def _region(table, path):
    """A region is `box = [[x0, y0], [x1, y1]]` or `polygon = [[x, y], ...]`."""
    shapes = [k for k in ("box", "polygon") if k in table]
    if len(shapes) != 1:
        raise ConfigError(f"{path}: give exactly one of 'box' or 'polygon'")
    if shapes[0] == "box":
        box = table["box"]
        if not isinstance(box, list) or len(box) != 2:
            raise ConfigError(f"{path}.box: expected [[x0, y0], [x1, y1]], got {box!r}")
        (x0, y0), (x1, y1) = _point(box[0], f"{path}.box[0]"), _point(box[1], f"{path}.box[1]")
        if not (x1 > x0 and y1 > y0):
            raise ConfigError(f"{path}.box: the second corner must be above and right of the first")
        return Region(((x0, y0), (x1, y0), (x1, y1), (x0, y1)))
    poly = table["polygon"]
    if not isinstance(poly, list) or len(poly) < 3:
        raise ConfigError(f"{path}.polygon: expected at least 3 points [[x, y], ...]")
    pts = tuple(_point(p, f"{path}.polygon[{k}]") for k, p in enumerate(poly))
    area = 0.5 * sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(pts, pts[1:] + pts[:1]))
    if abs(area) <= 0:
        raise ConfigError(f"{path}.polygon: has zero area")
    return Region(pts)


def _dataclass_table(cls, table, path, checks):
    """Read a table into a frozen dataclass, using the defaults for absent keys; a key without a
    default must be there."""
    names = [f.name for f in fields(cls)]
    _check_keys(table, names, path)
    required = [f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING]
    for key in required:
        if key not in table:
            raise ConfigError(f"{path}.{key}: missing; {path} needs {', '.join(required)}")
    values = {}
    for key, value in table.items():
        values[key] = checks[key](value, f"{path}.{key}")
    return cls(**values)


def _solver(table, path="solver"):
    pos = lambda v, p: _number(v, p, positive=True)  # noqa: E731
    frac = lambda v, p: _number(v, p, positive=True, maximum=1.0)  # noqa: E731
    checks = {
        "l0": pos, "dt": pos,
        "courant": lambda v, p: _number(v, p, minimum=0.0, maximum=1.0),
        "courant_limit": frac,
        "adapt_dt": _boolean,
        "precision": lambda v, p: _string(v, p, ("float32", "float64")),
        "re_number_density": lambda v, p: _number(v, p, minimum=1.2, maximum=5.0),
        "re_laplacian": lambda v, p: _number(v, p, minimum=1.2, maximum=5.0),
        "surface_beta": lambda v, p: _number(v, p, minimum=0.5, maximum=1.0),
        "compressibility": lambda v, p: _number(v, p, minimum=0.0),
        "relaxation": frac,
        "pressure_tolerance": lambda v, p: _number(v, p, positive=True, maximum=0.1),
        "max_pressure_iterations": lambda v, p: _number(v, p, integer=True, minimum=1,
                                                        maximum=MAX_KERNEL_INT),
        "pressure_solver": lambda v, p: _string(v, p, ("auto", "one_kernel", "kernel_per_phase")),
        "collision_distance": lambda v, p: _number(v, p, minimum=0.0, maximum=1.0),
        "collision_restitution": lambda v, p: _number(v, p, minimum=0.0, maximum=1.0),
        "max_neighbours": lambda v, p: _number(v, p, integer=True, minimum=8, maximum=512),
        "max_speed": lambda v, p: _number(v, p, positive=True),
        "pressure_gradient": lambda v, p: _string(v, p, ("minimum", "constraint")),
        "pressure_source": lambda v, p: _string(v, p, ("density", "mixed")),
    }
    cfg = _dataclass_table(SolverConfig, table, path, checks)
    if cfg.re_laplacian < cfg.re_number_density:
        raise ConfigError(f"{path}.re_laplacian: must be >= re_number_density "
                          f"({cfg.re_number_density}); got {cfg.re_laplacian}")
    return cfg


def _boolean(value, path):
    if not isinstance(value, bool):
        raise ConfigError(f"{path}: expected true or false, got {value!r}")
    return value


def _materials(table, path="materials"):
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{path}: expected at least one material table, e.g. [materials.water]")
    out = {}
    for name, mat in table.items():
        _check_keys(mat, ("density", "viscosity", "phase"), f"{path}.{name}")
        for key in ("density", "viscosity"):
            if key not in mat:
                raise ConfigError(f"{path}.{name}.{key}: missing (density in kg/m^3, "
                                  f"viscosity kinematic in m^2/s)")
        # A material called water is the liquid phase unless it says otherwise.
        phase = _string(mat.get("phase", "water" if name == "water" else "sediment"),
                        f"{path}.{name}.phase", ("water", "sediment"))
        out[name] = Material(name, _number(mat["density"], f"{path}.{name}.density", positive=True),
                             _number(mat["viscosity"], f"{path}.{name}.viscosity", minimum=0.0),
                             phase)
    return out


def _list_of_tables(value, path):
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ConfigError(f"{path}: expected an array of tables ([[{path}]])")
    return value


def _output(table, path="output"):
    _check_keys(table, ("interval", "front", "bottom_pressure", "rebounds", "gauges", "slide",
                        "snapshots", "checkpoint_interval"), path)
    interval = _number(table.get("interval", 0.01), f"{path}.interval", positive=True)
    checkpoint_interval = None
    if "checkpoint_interval" in table:
        checkpoint_interval = _number(table["checkpoint_interval"], f"{path}.checkpoint_interval",
                                      positive=True)
    front = bottom = None
    if "front" in table:
        front = _dataclass_table(FrontOutput, table["front"], f"{path}.front", {
            "origin": _number, "column_width": lambda v, p: _number(v, p, positive=True)})
    if "bottom_pressure" in table:
        def x_range(v, p):
            a, b = _point(v, p)
            if b <= a:
                raise ConfigError(f"{p}: expected [x_min, x_max] with x_max > x_min")
            return (a, b)
        bottom = _dataclass_table(BottomPressureOutput, table["bottom_pressure"],
                                  f"{path}.bottom_pressure",
                                  {"x": x_range, "depth": lambda v, p: _number(v, p, positive=True)})
    rebounds = None
    if "rebounds" in table:
        rebounds = _dataclass_table(ReboundOutput, table["rebounds"], f"{path}.rebounds",
                                    {"body": lambda v, p: _number(v, p, integer=True, minimum=0)})
    gauges = slide = None
    if "gauges" in table:
        gauges = _dataclass_table(GaugeOutput, table["gauges"], f"{path}.gauges", {
            "x": _number_list, "level": _number,
            "width": lambda v, p: _number(v, p, positive=True)})
    if "slide" in table:
        slide = _dataclass_table(SlideOutput, table["slide"], f"{path}.slide", {
            "level": _number, "slope": lambda v, p: _number(v, p, positive=True, maximum=89.0)})
    snapshots = ()
    if "snapshots" in table:
        snapshots = tuple(sorted(_number_list(table["snapshots"], f"{path}.snapshots", minimum=0.0)))
    return OutputConfig(interval, front, bottom, rebounds, gauges, slide, snapshots,
                        checkpoint_interval=checkpoint_interval)


def _number_list(value, path, **limits):
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: expected a non-empty list of numbers, got {value!r}")
    return tuple(_number(v, f"{path}[{k}]", **limits) for k, v in enumerate(value))


TOP_KEYS = ("name", "description", "duration", "gravity", "solver", "materials", "walls", "fluids",
            "output", "bodies", "dem", "gates", "fills", "packing", "preset")


def _body(t, path, materials):
    _check_keys(t, ("material", "particles", "centre", "mask", "origin"), path)
    if "material" not in t:
        raise ConfigError(f"{path}.material: missing; one of {', '.join(materials)}")
    mat = _string(t["material"], f"{path}.material", tuple(materials))
    if ("particles" in t) == ("mask" in t):
        raise ConfigError(f"{path}: give either 'particles' with 'centre' (a compact clast) or "
                          f"'mask' with 'origin' (a drawn shape)")
    if "particles" in t:
        n = _number(t["particles"], f"{path}.particles", integer=True)
        if n < 2:
            raise ConfigError(f"{path}.particles: a rigid body needs at least 2 particles, got {n}")
        if "centre" not in t:
            raise ConfigError(f"{path}.centre: missing; the clast's centre [x, y] in metres")
        return Body(mat, particles=n, centre=_point(t["centre"], f"{path}.centre"))
    mask = t["mask"]
    if not isinstance(mask, list) or not mask or not all(isinstance(r, str) for r in mask):
        raise ConfigError(f"{path}.mask: expected a list of strings of '#' and '.'")
    if "origin" not in t:
        raise ConfigError(f"{path}.origin: missing; the bottom-left cell's centre [x, y]")
    return Body(mat, mask=tuple(mask), origin=_point(t["origin"], f"{path}.origin"))


def _fill(t, path, materials):
    _check_keys(t, ("box", "polygon", "solid_particles", "clasts", "material"), path)
    if "solid_particles" not in t:
        raise ConfigError(f"{path}.solid_particles: missing; how many solid particles the pile holds")
    total = _number(t["solid_particles"], f"{path}.solid_particles", integer=True, minimum=1)
    material = None
    if "material" in t:
        material = _string(t["material"], f"{path}.material", tuple(materials))
    clasts = []
    for k, c in enumerate(_list_of_tables(t.get("clasts", []), f"{path}.clasts")):
        cp = f"{path}.clasts[{k}]"
        _check_keys(c, ("particles", "count", "material"), cp)
        for key in ("particles", "count"):
            if key not in c:
                raise ConfigError(f"{cp}.{key}: missing (particles per clast, number of clasts)")
        n = _number(c["particles"], f"{cp}.particles", integer=True)
        if n < 2:
            raise ConfigError(f"{cp}.particles: a rigid body needs at least 2 particles, got {n}")
        count = _number(c["count"], f"{cp}.count", integer=True, minimum=1)
        mat = c.get("material", material)
        if mat is None:
            raise ConfigError(f"{cp}.material: missing (the fill has no material to inherit); one of "
                              f"{', '.join(materials)}")
        clasts.append(Clasts(n, count, _string(mat, f"{cp}.material", tuple(materials))))
    in_clasts = sum(c.particles * c.count for c in clasts)
    if in_clasts > total or (material is None and in_clasts != total):
        raise ConfigError(f"{path}.solid_particles: {total}, but the clasts hold {in_clasts}; with a "
                          f"fill material the clasts may hold at most solid_particles, without one exactly")
    return Fill(_region(t, path), total, tuple(clasts), material)


def _packing(table, path="packing"):
    pos = lambda v, p: _number(v, p, positive=True)  # noqa: E731
    cfg = _dataclass_table(PackingConfig, table, path, {"max_time": pos, "rest_speed": pos,
                                                        "min_time": lambda v, p: _number(v, p, minimum=0.0),
                                                        "seed": lambda v, p: _number(v, p, minimum=0, integer=True),
                                                        "fluid_time": lambda v, p: _number(v, p, minimum=0.0),
                                                        "preset": lambda v, p: _string(v, p, tuple(PRESETS))})
    for key in ("min_time", "fluid_time"):
        if getattr(cfg, key) > cfg.max_time:
            raise ConfigError(f"{path}.{key}: must be <= max_time ({cfg.max_time}); got {getattr(cfg, key)}")
    return cfg


def _dem(table, path="dem"):
    nonneg = lambda v, p: _number(v, p, minimum=0.0)  # noqa: E731
    return _dataclass_table(DEMConfig, table, path, {
        "k_n": lambda v, p: _number(v, p, positive=True), "k_s": nonneg,
        "eta_n": nonneg, "eta_s": nonneg, "mu_f": nonneg,
        "substeps": lambda v, p: _number(v, p, integer=True, minimum=1, maximum=100000),
        "cohesion": _boolean, "sediment_contacts": _boolean})


def scene_from_dict(data, source=""):
    _check_keys(data, TOP_KEYS, "")
    data = {"fluids": [], **data}
    if "preset" in data:
        data = with_preset(data, data["preset"])
    for key in ("name", "duration", "materials", "walls"):
        if key not in data:
            raise ConfigError(f"{key}: missing; a scene needs name, duration, materials and walls")
    name = _string(data["name"], "name")
    description = _string(data.get("description", ""), "description")
    duration = _number(data["duration"], "duration", positive=True)
    gravity = _point(data.get("gravity", [0.0, -9.81]), "gravity")
    solver = _solver(data.get("solver", {}))
    materials = _materials(data["materials"])
    walls = tuple(_region(t, f"walls[{k}]") for k, t in enumerate(_list_of_tables(data["walls"], "walls")))
    if not walls:
        raise ConfigError("walls: a scene needs at least one wall region")
    fluids = []
    for k, t in enumerate(_list_of_tables(data["fluids"], "fluids")):
        path = f"fluids[{k}]"
        _check_keys(t, ("material", "box", "polygon"), path)
        if "material" not in t:
            raise ConfigError(f"{path}.material: missing; one of {', '.join(materials)}")
        mat = _string(t["material"], f"{path}.material", tuple(materials))
        fluids.append(FluidBlock(mat, _region(t, path)))
    output = _output(data.get("output", {}))
    bodies = tuple(_body(t, f"bodies[{k}]", materials)
                   for k, t in enumerate(_list_of_tables(data.get("bodies", []), "bodies")))
    dem = _dem(data.get("dem", {}))
    gates = tuple(_region(t, f"gates[{k}]") for k, t in enumerate(_list_of_tables(data.get("gates", []), "gates")))
    fills = tuple(_fill(t, f"fills[{k}]", materials)
                  for k, t in enumerate(_list_of_tables(data.get("fills", []), "fills")))
    packing = _packing(data.get("packing", {}))
    if packing.fluid_time > 0 and bodies:
        # a free body would move in the settling water and then be put back where it was drawn
        raise ConfigError(f"packing.fluid_time: must be 0 in a scene with [[bodies]] ({len(bodies)} here); "
                          f"got {packing.fluid_time}")
    scene = SceneConfig(name, description, duration, gravity, solver, materials, walls,
                        tuple(fluids), output, bodies, dem, gates, fills, packing, source, data.get("preset"))
    _check_geometry(scene)
    check_run_size(scene)
    if output.rebounds is not None and output.rebounds.body >= len(bodies):
        raise ConfigError(f"output.rebounds.body: the scene has {len(bodies)} bodies, "
                          f"got {output.rebounds.body}")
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
    for k, body in enumerate(scene.bodies):
        key, (x, y) = ("centre", body.centre) if body.particles else ("origin", body.origin)
        if not (wx0 <= x <= wx1 and wy0 <= y <= wy1):
            raise ConfigError(f"bodies[{k}].{key}: [{x:g}, {y:g}] m lies outside the tank "
                              f"[{wx0:g}, {wx1:g}] x [{wy0:g}, {wy1:g}] m")


def check_run_size(scene):
    """Refuse a scene whose lattice or output schedule no run could hold (checked again after
    command-line overrides)."""
    (wx0, wy0), (wx1, wy1) = tank_bounds(scene)
    l0 = scene.solver.l0
    sites = (wx1 - wx0) / l0 * ((wy1 - wy0) / l0)  # a float: inf rather than a huge integer
    if sites > MAX_LATTICE_SITES:
        raise ConfigError(f"solver.l0: {l0:g} m makes {sites:.3g} lattice sites in the tank, more than "
                          f"{MAX_LATTICE_SITES:,}; choose a coarser spacing")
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


def load_scene(name_or_path, preset=None):
    """The scene, with ``preset`` (a name in PRESETS, the command line's --preset) replacing the
    file's own knobs of that preset."""
    path = resolve_scene_path(name_or_path)
    data = read_scene_data(path)
    if preset is not None:
        _string(preset, "--preset", tuple(PRESETS))
        data = merged(data, {"preset": preset, **PRESETS[preset]})
    return scene_from_dict(data, source=str(path))
