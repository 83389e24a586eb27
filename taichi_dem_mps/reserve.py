"""Room for clasts added while a simulation runs (the sandbox's drops).

Every Taichi field is sized when the simulation is built, so a drop cannot grow the particle
store or the body list. A ``Reserve`` keeps back, at build time, a pool of REMOVED particles (every
stage ignores them) at the end of the store and spare rigid-body slots; ``drop_clast`` turns the
next pool particles into a new body. The rigid projection and the DEM stage hold the pool from the
start (see rigid.py), so nothing is rebuilt or recompiled by a drop.
"""

from dataclasses import dataclass, replace

import numpy as np

from .config import Material, tank_bounds
from .geometry import inside
from .particles import BODY, REMOVED, fixed_mask, fluid_mask
from .rigid import compact_cluster

# The paper's solid: specific gravity 2.65; the viscosity only matters where the clast's members
# pair with fluid in the viscous term, and it is that of water.
STONE = Material("stone", 2650.0, 1e-6, "sediment")
# A fluid particle closer than this (x l0) to a member of a dropped clast sits inside the clast's
# cells and is taken out, as the scene build lets a clast displace the fluid it is placed in;
# fluid at the lattice spacing stays.
DISPLACE_WITHIN = 0.9


class DropRefused(ValueError):
    """A clast cannot go where it was asked: outside the tank, into a wall or another body, or
    the reserve is used up. The message says which."""


@dataclass(frozen=True)
class Reserve:
    bodies: int = 24  # spare body slots
    particles: int = 240  # pool particles: 20 cobbles of 12, or 60 gravel clasts of 4
    material: Material = STONE

    def extend(self, layout):
        """The layout with the pool appended (REMOVED, at rest, in no fill, parked at the lattice
        box's corner) and the clast material added to its materials if it is not there yet."""
        materials = list(layout.materials)
        if self.material not in materials:
            materials.append(self.material)
        index = materials.index(self.material)
        n = self.particles
        return replace(
            layout,
            x=np.concatenate([layout.x, np.tile(np.asarray(layout.lower, float), (n, 1))]),
            kind=np.concatenate([layout.kind, np.full(n, REMOVED, layout.kind.dtype)]),
            material=np.concatenate([layout.material, np.full(n, index, layout.material.dtype)]),
            body=np.concatenate([layout.body, np.full(n, -1, layout.body.dtype)]),
            fill=np.concatenate([layout.fill, np.full(n, -1, layout.fill.dtype)]),
            v=np.concatenate([layout.v, np.zeros((n, 2))]),
            materials=materials)

    def pool(self, n_particles):
        """Store ids of the pool in a store of n_particles built from an extended layout."""
        return np.arange(n_particles - self.particles, n_particles)


def drop_clast(sim, n_particles, centre):
    """Add a rigid clast of ``n_particles`` at rest, centred near ``centre`` (m) on the l0 lattice,
    to a running simulation built with a Reserve; returns its body id. Fluid particles inside its
    cells are taken out. Raises DropRefused (and changes nothing) if it would leave the tank, touch
    a wall or another body, or the reserve is used up."""
    if sim.reserve is None:
        raise DropRefused("this simulation was built without a Reserve: nothing can be added")
    l0 = sim.scene.solver.l0
    x = compact_cluster(n_particles, l0, centre, lattice_origin=(0.5 * l0, 0.5 * l0))
    snap = sim.particles.snapshot()
    check_room(sim.scene, x, snap, l0)
    try:
        b = sim.bodies.add_body(x)
    except ValueError as err:
        raise DropRefused(f"the reserve is used up: {err}") from None
    displace_fluid(sim, x, snap, l0)
    # the next step's explicit stage reads the lists of the last search: include the new members
    sim.cells.build()
    sim.mps.lists_rebuilt()
    return b


def check_room(scene, x, snap, l0):
    (x0, y0), (x1, y1) = tank_bounds(scene)
    if (x[:, 0] < x0).any() or (x[:, 0] > x1).any() or (x[:, 1] < y0).any() or (x[:, 1] > y1).any():
        raise DropRefused(f"outside the tank [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}] m")
    # a wall region's inner part holds no particles (only the layers the operators reach are kept)
    if any(inside(wall, x[:, 0], x[:, 1]).any() for wall in scene.walls):
        raise DropRefused("inside a wall")
    obstacle = fixed_mask(snap["kind"]) | (snap["kind"] == BODY)
    # discs of diameter l0 may touch but not overlap (a touching pair has no DEM force)
    if (_distances(x, snap["x"][obstacle]) < l0 * (1.0 - 1e-6)).any():
        raise DropRefused("overlaps a wall or another clast")


def displace_fluid(sim, x, snap, l0):
    fluid = np.flatnonzero(fluid_mask(snap["kind"]))
    inside_clast = fluid[(_distances(x, snap["x"][fluid]) < DISPLACE_WITHIN * l0).any(axis=0)]
    for i in inside_clast:
        sim.particles.kind[int(i)] = REMOVED


def _distances(a, b):
    """(len(a), len(b)) distances between two point sets (m)."""
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
