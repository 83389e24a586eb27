"""How much memory a run will take, told from the scene alone, before anything is allocated.

A run's memory is its Taichi fields (per particle: the neighbour list and the per-pair
geometry, the pressure matrix's full rows and packed lower triangle, the particle and solver
vectors; per cell of the neighbour grid; per DEM particle: the contact history), the numpy
layout it starts from, and, while a checkpoint is written, a numpy copy of every field
(checkpoint.save reads them all before writing). Before the fields exist, building the layout
takes its own peak over the whole lattice of the tank. The larger of the two peaks, on top of
what a started Taichi holds, is the estimate; the host's available memory is the limit.

Nothing here imports Taichi or numpy: a scene too big for the machine is refused at once.
On a GPU (--arch cuda/vulkan) the fields live in the device's memory, which this does not
read (no device to measure it on here): the host's check still holds for the layout and the
checkpoint copies.
"""

import math
import os
from dataclasses import dataclass

# Bytes each lattice site of the tank takes at the peak of geometry.build_layout (coordinates,
# masks, the depth into walls, the owner of each site, matplotlib's point array): 63-71
# measured with tracemalloc on dam_break and sediment_fluid_cobbles, 0.001-0.0025 m
# (docs/performance.md); rounded up.
LAYOUT_BUILD_BYTES_PER_SITE = 80
# Bytes per particle of the layout the run keeps (geometry.Layout: x, v, kind, material, body,
# fill): 52 measured as above; the recorders' snapshot of x, v, p, kind, body adds 52 more.
LAYOUT_BYTES_PER_PARTICLE = 52 + 52
# What a started Taichi process holds before its fields (the LLVM runtime, compiled kernels,
# Python and numpy): peak RSS of a run of 832 particles, dam_break at l0 = 0.02 m, measured
# 0.20 GB (docs/performance.md); rounded up.
BASE_BYTES = 250e6
# dem.DEMContacts' max_contacts: candidate slots per DEM particle (the scenes keep its default).
MAX_CONTACTS = 16
I32 = 4
REAL_BYTES = {"float32": 4, "float64": 8}


def per_particle_bytes(max_neighbours, real):
    """Field bytes per particle, whatever the scene: ``real`` is 4 or 8.

    Per neighbour slot: the list (cells.nbr, one spare slot), the pair weight and 1/r
    (mps.pair_w, pair_inv_r), the per-phase driver's full rows (pressure.off, col) and the
    one-kernel driver's packed lower triangle (pressure.lower, lower_col: half the slots).
    Vectors: 31 of ``real`` (particle state, sorted positions, the two CG drivers' vectors)
    and 16 of int32 (kinds, flags, cell and row bookkeeping); two more of ``real`` cover the
    pressure schemes' own (mps.p_hat for cmps; pressure.n_start and rate_start for hs_ecs),
    under 1 % of the total."""
    slots = max_neighbours * (2 * real + real + I32 + (real + I32) / 2) + (max_neighbours + 1) * I32
    return slots + 33 * real + 16 * I32


def dem_bytes(n_dem, n_segments, real):
    """The DEM's fields for ``n_dem`` contact particles: each candidate slot's partner, bond and
    tangential spring, now and a step ago; a spring and a flag per wall segment; the particle's
    force, torque, start state and step."""
    per = MAX_CONTACTS * 2 * (2 * I32 + real) + n_segments * (real + I32) + 2 * I32 + 9 * real
    return n_dem * per


def polygon_area(points):
    return abs(sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(points, points[1:] + points[:1]))) / 2


def inner_perimeter(points, tank):
    """The length of a wall polygon's edges that do not lie on the tank's bounding box: an edge
    on it has nothing beyond it (nothing may start outside the tank), so no layers."""
    (x0, y0), (x1, y1) = tank

    def on_box(a, b):
        return any(a[k] == b[k] == edge for k, edge in ((0, x0), (0, x1), (1, y0), (1, y1)))
    return sum(math.dist(a, b) for a, b in zip(points, points[1:] + points[:1]) if not on_box(a, b))


@dataclass(frozen=True)
class Estimate:
    particles: float
    fields: float  # bytes of the Taichi fields
    bytes: float  # the run's peak


def estimate(scene, tank):
    """The run's peak memory (bytes) and particle count, from the scene alone. ``tank``: the
    walls' bounding box ((x0, y0), (x1, y1)), as config.tank_bounds gives it.

    Particles: the fluid blocks' area over l0^2, the fills' and bodies' own counts, and for the
    walls the kept layers (geometry.wall_layers) along every wall and gate polygon's edges
    inside the tank. An edge that faces no fluid (a wall's top, a face of one wall against
    another) is counted too, so this overstates the walls, which at a spacing small enough to
    matter are a few percent of the particles."""
    s = scene.solver
    l0 = s.l0
    real = REAL_BYTES[s.precision]
    fluid = sum(polygon_area(list(b.region.polygon)) for b in scene.fluids) / l0 / l0  # l0**2 may underflow
    solids = sum(f.solid_particles for f in scene.fills)
    bodies = sum(b.particles or sum(row.count("#") for row in b.mask) for b in scene.bodies)
    layers = 1 + math.floor(s.re_laplacian + 1e-9)  # geometry.wall_layers
    walls = layers * sum(inner_perimeter(list(w.polygon), tank) for w in (*scene.walls, *scene.gates)) / l0
    n = fluid + solids + bodies + walls
    (x0, y0), (x1, y1) = tank
    # the neighbour grid: cells of re_lap / 2 over the tank and half its height above it (floats,
    # rounded up: a spacing far too small gives inf, refused, rather than a huge integer)
    cell = s.re_laplacian * l0 / 2
    cells = ((x1 - x0) / cell + 1) * (1.5 * (y1 - y0) / cell + 1)
    fields = n * per_particle_bytes(s.max_neighbours, real) + cells * 3 * I32
    if scene.fills or scene.bodies or scene.dem.sediment_contacts:
        n_dem = solids + bodies
        segments = sum(len(w.polygon) for w in scene.walls)
        # rigid bodies' member lists and the DEM's carried velocity span every particle
        fields += dem_bytes(n_dem, segments, real) + n * (I32 + 4 * real)
    sites = (x1 - x0) / l0 * ((y1 - y0) / l0)
    kept = n * LAYOUT_BYTES_PER_PARTICLE
    peak = max(sites * LAYOUT_BUILD_BYTES_PER_SITE, kept + 2 * fields)
    return Estimate(n, fields, BASE_BYTES + peak)


def available_bytes():
    """Memory a new run may take: the kernel's MemAvailable, or less where a cgroup (a batch
    job, a container) caps this process lower. None where neither can be read."""
    found = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
    except OSError:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            pass
    try:
        with open("/sys/fs/cgroup/memory.max") as fh:
            cap = fh.read().strip()
        with open("/sys/fs/cgroup/memory.current") as fh:
            used = int(fh.read())
        if cap != "max":
            found.append(int(cap) - used)
    except (OSError, ValueError):
        pass
    return min(found) if found else None


def fitting_spacing(scene, tank, limit):
    """A spacing at which the run's estimate fits in ``limit`` bytes (None if none does: the
    base alone is over it). The particles go as 1/l0^2, so the memory above the base does too;
    the walls' share and the rounding take a few more tries."""
    from dataclasses import replace
    if limit <= BASE_BYTES:
        return None
    l0 = scene.solver.l0
    need = estimate(scene, tank).bytes
    if not math.isfinite(need):
        return None
    l0 *= math.sqrt((need - BASE_BYTES) / (limit - BASE_BYTES))
    for _ in range(50):
        step = 10.0 ** (math.floor(math.log10(l0)) - 1)
        l0 = math.ceil(l0 / step) * step  # two significant figures, rounded up
        if estimate(replace(scene, solver=replace(scene.solver, l0=l0)), tank).bytes <= limit:
            return l0
        l0 *= 1.05
    return None
