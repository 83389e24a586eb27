"""From a scene's regions to particles on the l0 lattice.

Every particle sits on the lattice ((i + 1/2) l0, (j + 1/2) l0), so blocks, walls and bodies fit
together without overlaps. Wall regions are filled solid; a solid site becomes a wall particle
(pressure solved) if it touches open space, a dummy particle if it lies within the reach of the
Laplacian radius behind that, and is dropped if deeper: the scene can draw walls as thick as it
likes and only the layers the operators need are kept.
"""

import math
from dataclasses import dataclass

import numpy as np

from .config import ConfigError, tank_bounds
from .particles import BODY, DUMMY, SEDIMENT, WALL, WATER
from .rigid import compact_cluster, shape_from_mask


@dataclass
class Layout:
    x: np.ndarray  # (N, 2) positions, m
    kind: np.ndarray  # (N,) particle kind
    material: np.ndarray  # (N,) index into materials (-1 for walls)
    body: np.ndarray  # (N,) rigid-body id (-1 if none)
    materials: list  # Material objects in index order
    lower: tuple  # lower-left corner of the lattice box (m)
    upper: tuple  # upper-right corner (m)
    fill: np.ndarray = None  # (N,) index of the fill a particle belongs to (-1 if none)
    n_bodies: int = 0
    v: np.ndarray = None  # (N, 2) initial velocities, m/s (zero unless a packing set them)
    wall_segments: np.ndarray = None  # (M, 6) the walls as drawn: edge a, edge b, outward normal

    def __post_init__(self):
        n = len(self.kind)
        if self.wall_segments is None:
            self.wall_segments = np.zeros((0, 6))
        if self.fill is None:
            self.fill = np.full(n, -1, dtype=np.int32)
        if self.v is None:
            self.v = np.zeros((n, 2))


def wall_layers(l0, re_lap):
    """Wall + dummy layers so a wall particle has a full neighbourhood within re_lap."""
    return 1 + int(math.floor(re_lap / l0 + 1e-9))


def lattice(lower, upper, l0):
    i0, j0 = math.floor(lower[0] / l0 + 1e-9), math.floor(lower[1] / l0 + 1e-9)
    i1, j1 = math.ceil(upper[0] / l0 - 1e-9), math.ceil(upper[1] / l0 - 1e-9)
    xs = (np.arange(i0, i1) + 0.5) * l0
    ys = (np.arange(j0, j1) + 0.5) * l0
    return np.meshgrid(xs, ys, indexing="xy")


def inside(region, gx, gy):
    """Which of the points (gx, gy) lie inside the region's polygon, by the crossing-number test
    (Haines, Graphics Gems IV, 1994) written as matplotlib's Path.contains_points writes it, to
    the comparison: a site on an edge falls on the same side, so layouts are those matplotlib
    gave (tests/test_geometry.py). Importing matplotlib took 0.23 s of every run's start-up."""
    poly = np.asarray(region.polygon, dtype=np.float64)
    result = np.zeros(np.shape(gx), dtype=bool)
    x0, y0 = poly[-1]
    above0 = y0 >= gy
    for x1, y1 in poly:
        above1 = y1 >= gy
        result ^= (above0 != above1) & (((y1 - gy) * (x0 - x1) >= (x1 - gx) * (y0 - y1)) == above1)
        x0, y0, above0 = x1, y1, above1
    return result


def depth_into_solid(solid, max_depth):
    """Chebyshev distance, in lattice steps, from each solid site to the nearest open site
    (0 for open sites, max_depth + 1 where farther than max_depth)."""
    depth = np.where(solid, max_depth + 1, 0)
    reached = ~solid
    for d in range(1, max_depth + 1):
        grown = reached.copy()
        grown[1:, :] |= reached[:-1, :]
        grown[:-1, :] |= reached[1:, :]
        grown[:, 1:] |= grown[:, :-1].copy()
        grown[:, :-1] |= grown[:, 1:].copy()
        newly = grown & ~reached
        depth[newly] = d
        reached = grown
    return depth


def phase_kind(material):
    return WATER if material.phase == "water" else SEDIMENT


def build_layout(scene, packing=False):
    """The particles of a scene at t = 0; with ``packing``, those of its packing run instead: the
    gates stand as walls and only the fills are there (the fluid blocks join at t = 0, unless
    ``packing.fluid_time`` lets them settle too). Gate sites are kept free of fluid in both, so
    the two layouts hold the same fill particles in the same order."""
    s = scene.solver
    l0 = s.l0
    lower, upper = tank_bounds(scene)
    gx, gy = lattice(lower, upper, l0)  # its size was bounded when the scene was read
    if not gx.size:
        raise ConfigError(f"solver.l0: {l0:g} m leaves no lattice site in the tank "
                          f"[{lower[0]:g}, {upper[0]:g}] x [{lower[1]:g}, {upper[1]:g}] m")
    solid = np.zeros(gx.shape, dtype=bool)
    for wall in scene.walls:
        solid |= inside(wall, gx, gy)
    gated = np.zeros(gx.shape, dtype=bool)
    for gate in scene.gates:
        gated |= inside(gate, gx, gy) & ~solid
    if packing:
        solid |= gated
    layers = wall_layers(l0, s.re_laplacian * l0)
    depth = depth_into_solid(solid, layers)
    blocked = solid | gated

    # owner: the fluid block (fluids[k] -> k) or fill (fills[f] -> len(fluids) + f) of a site
    owner = np.full(gx.shape, -1, dtype=np.int64)
    materials = list(scene.materials.values())
    index = {m.name: k for k, m in enumerate(materials)}
    owner_material = [index[b.material] for b in scene.fluids] + \
                     [index[f.material] if f.material else -1 for f in scene.fills]
    for k, block in enumerate(scene.fluids):
        mask = inside(block.region, gx, gy) & ~blocked
        if not mask.any():
            raise ConfigError(f"fluids[{k}]: contains no open lattice site at l0 = {l0:g} m "
                              f"(too small, or entirely inside a wall)")
        clash = mask & (owner >= 0)
        if clash.any():
            other = int(owner[clash][0])
            raise ConfigError(f"fluids[{k}]: overlaps fluids[{other}]")
        owner[mask] = k

    body_of = place_bodies(scene, gx, gy, blocked, l0)
    clast_material = [index[b.material] for b in scene.bodies]
    for f, fill in enumerate(scene.fills):
        fluid, clasts = fill_pile(fill, f"fills[{f}]", gx, gy, blocked | (owner >= 0) | (body_of >= 0), l0)
        owner[fluid] = len(scene.fluids) + f
        for sites, material in clasts:
            body_of[sites] = len(clast_material)
            clast_material.append(index[material])
    owner[body_of >= 0] = -1  # a clast displaces the fluid it is placed in
    n_fluids = len(scene.fluids)
    if packing and not scene.packing.fluid_time:
        owner[(owner >= 0) & (owner < n_fluids)] = -1
    fill_of_body = np.array([-1] * len(scene.bodies) + [
        f for f, fill in enumerate(scene.fills) for c in fill.clasts for _ in range(c.count)], dtype=np.int32)

    fluid_sites = owner >= 0
    xs, ks, ms, bs, fs = [], [], [], [], []
    order = np.argsort(owner[fluid_sites], kind="stable")
    fx, fy = gx[fluid_sites][order], gy[fluid_sites][order]
    owners = owner[fluid_sites][order]
    fmat = np.array([owner_material[o] for o in owners], dtype=np.int64)
    xs.append(np.column_stack([fx, fy]))
    ks.append(np.array([phase_kind(materials[m]) for m in fmat], dtype=np.int32))
    ms.append(fmat)
    bs.append(np.full(len(fx), -1, dtype=np.int32))
    fs.append(np.where(owners >= n_fluids, owners - n_fluids, -1).astype(np.int32))
    if clast_material:
        sites = body_of >= 0
        order = np.argsort(body_of[sites], kind="stable")
        ids = body_of[sites][order]
        xs.append(np.column_stack([gx[sites][order], gy[sites][order]]))
        ks.append(np.full(len(ids), BODY, dtype=np.int32))
        ms.append(np.array([clast_material[b] for b in ids], dtype=np.int64))
        bs.append(ids.astype(np.int32))
        fs.append(fill_of_body[ids])
    for kind, mask in ((WALL, depth == 1), (DUMMY, (depth >= 2) & (depth <= layers))):
        xs.append(np.column_stack([gx[mask], gy[mask]]))
        ks.append(np.full(mask.sum(), kind, dtype=np.int32))
        ms.append(np.full(mask.sum(), -1, dtype=np.int64))
        bs.append(np.full(mask.sum(), -1, dtype=np.int32))
        fs.append(np.full(mask.sum(), -1, dtype=np.int32))
    walls = list(scene.walls) + (list(scene.gates) if packing else [])
    x = np.concatenate(xs)
    order = spatial_order(x, l0)
    return Layout(x[order], np.concatenate(ks)[order], np.concatenate(ms)[order],
                  np.concatenate(bs)[order], materials, lower, upper, np.concatenate(fs)[order],
                  len(clast_material), wall_segments=edges_of(walls))


def spatial_order(x, l0):
    """Particle order: the even lattice columns left to right, then the odd ones, each column
    bottom to top. Taichi's CPU loops hand each thread one contiguous slice of the index range:
    with the kinds stored in blocks (fluid, then walls and dummies) one thread would get the cheap
    wall rows, and with the columns in plain order one side of the tank. In this order each half
    of the range spans the whole tank, at the price of a few more SSOR iterations, whose sweeps
    follow the index order (what a second core gains on this host: docs/performance.md). Depends
    only on position, so the fill particles keep the same order in the packing's layout and the
    run's."""
    column = np.round(x[:, 0] / l0).astype(np.int64)
    return np.lexsort((x[:, 1], column, column % 2))


def edges_of(regions):
    """(M, 6) edges of wall polygons, each polygon counter-clockwise (the winding number of
    wall_guard.py counts on it): start (x, y), end (x, y), unit normal out of the wall. The DEM
    contacts touch the walls as drawn (dem.py): on the lattice a slope is a staircase of wall
    particles whose steps lock clasts in place."""
    rows = []
    for region in regions:
        poly = np.asarray(region.polygon, dtype=np.float64)
        if np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]) < 0:
            poly = poly[::-1]
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            edge = b - a
            # the right-hand normal points out of a counter-clockwise polygon
            out = np.array([edge[1], -edge[0]]) / math.hypot(*edge)
            rows.append(np.concatenate([a, b, out]))
    return np.array(rows).reshape(-1, 6)


def clast_sizes(fill):
    """(particles, material) of each clast of a fill, the kinds interleaved in proportion (a
    two-size mixture is mixed through the pile, not layered by size)."""
    out = []
    for c in fill.clasts:
        out += [((k + 0.5) / c.count, c.particles, c.material) for k in range(c.count)]
    return [(n, m) for _, n, m in sorted(out, key=lambda e: (e[0], -e[1]))]


def fill_pile(fill, path, gx, gy, taken, l0):
    """Lattice masks of a fill: (fluid sites, [(clast sites, material), ...]).

    The fill's free sites are ranked from the lowest up (ties from the left); a pile of
    ``solid_particles`` takes the lowest, so its top is flat. Clast k of K is put at the first
    rank from (k + 1/2)/K of the pile where its compact shape fits (evenly spread through a
    mixture), or, with no fill material, at the lowest rank where it fits (a stack)."""
    free = inside(fill.region, gx, gy) & ~taken
    ranked = np.flatnonzero(free.ravel())
    ranked = ranked[np.lexsort((gx.ravel()[ranked], np.round(gy.ravel()[ranked] / l0)))]
    used = np.zeros(gx.shape, dtype=bool)
    x0, y0 = gx[0, 0], gy[0, 0]
    sizes = clast_sizes(fill)
    clasts = []
    for k, (n, material) in enumerate(sizes):
        start = int((k + 0.5) / len(sizes) * fill.solid_particles) if fill.material else 0
        for rank in list(range(start, len(ranked))) + list(range(start)):
            site = ranked[rank]
            pts = compact_cluster(n, l0, (gx.ravel()[site], gy.ravel()[site]), lattice_origin=(x0, y0))
            ij = np.rint((pts - (x0, y0)) / l0).astype(np.int64)
            rows, cols = ij[:, 1], ij[:, 0]
            if (rows < 0).any() or (cols < 0).any() or (rows >= gx.shape[0]).any() or (cols >= gx.shape[1]).any():
                continue
            if free[rows, cols].all() and not used[rows, cols].any():
                mask = np.zeros(gx.shape, dtype=bool)
                mask[rows, cols] = True
                used |= mask
                clasts.append((mask, material))
                break
        else:
            raise ConfigError(f"{path}: no room left in the region for clast {k + 1} of {len(sizes)} "
                              f"({n} particles); enlarge the region or use fewer clasts")
    fluid = np.zeros(gx.shape, dtype=bool)
    need = fill.solid_particles - int(used.sum())
    if need > 0:
        open_sites = ranked[~used.ravel()[ranked]]
        if len(open_sites) < need:
            raise ConfigError(f"{path}.solid_particles: the region has room for "
                              f"{len(open_sites) + int(used.sum())} at l0 = {l0:g} m, asked {fill.solid_particles}")
        fluid.ravel()[open_sites[:need]] = True
    return fluid, clasts


def body_sites(body, l0):
    if body.particles:
        return compact_cluster(body.particles, l0, body.centre, lattice_origin=(0.5 * l0, 0.5 * l0))
    return shape_from_mask(list(body.mask), l0, body.origin)


def place_bodies(scene, gx, gy, solid, l0):
    """Lattice map of body ids (-1 elsewhere); refuses a body that leaves the tank, enters a
    wall or overlaps another body."""
    body_of = np.full(gx.shape, -1, dtype=np.int64)
    x0, y0 = gx[0, 0], gy[0, 0]
    for b, body in enumerate(scene.bodies):
        path = f"bodies[{b}]"
        try:
            pts = body_sites(body, l0)
        except ValueError as err:
            raise ConfigError(f"{path}.mask: {err}") from None
        ij = np.rint((pts - (x0, y0)) / l0).astype(np.int64)
        if not np.allclose(x0 + ij[:, 0] * l0, pts[:, 0], atol=1e-6 * l0):
            raise ConfigError(f"{path}.origin: must be a lattice site ((i + 1/2) l0, (j + 1/2) l0)")
        cols, rows = ij[:, 0], ij[:, 1]
        if (cols < 0).any() or (rows < 0).any() or (cols >= gx.shape[1]).any() or (rows >= gx.shape[0]).any():
            raise ConfigError(f"{path}: lies outside the tank")
        if solid[rows, cols].any():
            raise ConfigError(f"{path}: overlaps a wall")
        taken = body_of[rows, cols]
        if (taken >= 0).any():
            raise ConfigError(f"{path}: overlaps bodies[{int(taken[taken >= 0][0])}]")
        body_of[rows, cols] = b
    return body_of
