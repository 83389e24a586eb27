"""Neighbour search: a cell-linked list built in kernels (counting sort + prefix sum).

The library prefix sum does not run on the CPU backend (SPEC 9), so the scan over cells is a
serial loop inside a kernel: there are few cells (O(N / particles-per-cell)), far fewer than
particles. Each particle then gets an explicit list of the particles within ``radius``; every
stage reads that list and applies its own, smaller cut-off.

Cells are ``radius / SPAN`` wide, so any pair within ``radius`` lies within SPAN cells of each
other in x and in y. Particles outside the grid are clamped into the edge cells: clamping never
increases the cell-index distance of two particles, so no pair is lost (escapes are caught
elsewhere). The cells of one grid row are consecutive in the sorted order, so the candidates of
a particle are 2 SPAN + 1 contiguous runs of it, read from a copy of the positions in that order.
"""

import math

import taichi as ti

from .failures import SimulationFailure
from .particles import DIM, REMOVED, takes_pressure

# Cells per list radius: finer cells cut the candidates a particle tests for its ~29 neighbours
# (~86 in 3 x 3 cells of 3.1 l0 at 1, ~60 in 5 x 5 at 2) but add cell runs to read; the search
# is 14 % faster at 2 than at 1 and gains no more at 3 (sediment_fluid, fast preset, 1 thread).
SPAN = 2


@ti.data_oriented
class CellList:
    def __init__(self, particles, lower, upper, radius, max_neighbours=64, close_radius=0.0):
        self.particles = particles
        self.radius = float(radius)
        self.max_neighbours = int(max_neighbours)
        self.lower = ti.Vector([float(lower[0]), float(lower[1])])
        self.cell = self.radius / SPAN
        self.nx = max(1, int(math.ceil((upper[0] - lower[0]) / self.cell)))
        self.ny = max(1, int(math.ceil((upper[1] - lower[1]) / self.cell)))
        n = particles.n_particles
        n_cells = self.nx * self.ny
        self.cell_of = ti.field(ti.i32, n)
        self.cell_count = ti.field(ti.i32, n_cells)
        self.cell_start = ti.field(ti.i32, n_cells + 1)
        self.cell_fill = ti.field(ti.i32, n_cells)
        self.sorted = ti.field(ti.i32, n)
        self.sorted_x = ti.Vector.field(DIM, particles.real, n)
        # one column more than the list holds: the branch-free build below writes every
        # candidate past a full list there
        self.nbr = ti.field(ti.i32, (n, self.max_neighbours + 1))
        self.nbr_count = ti.field(ti.i32, n)
        # entries j < i in i's list: the room the pressure solve packs row i's lower triangle in
        self.n_before = ti.field(ti.i32, n)
        self.overflow = ti.field(ti.i32, ())
        # Pairs closer than close_radius are rare; flagging them while the distances are at hand
        # lets the collision stage skip every other particle.
        self.close_radius = float(close_radius)
        self.has_close = ti.field(ti.i32, n)

    @ti.func
    def cell_coords(self, x):
        c = ti.floor((x - self.lower) / self.cell, ti.i32)
        return ti.Vector([ti.math.clamp(c[0], 0, self.nx - 1), ti.math.clamp(c[1], 0, self.ny - 1)])

    @ti.kernel
    def build_lists(self):
        """Counting sort into cells, then each particle's list; one launch, four passes."""
        # pass 1: count particles per cell
        for c in self.cell_count:
            self.cell_count[c] = 0
        for i in self.cell_of:
            if self.particles.kind[i] != REMOVED:
                c = self.cell_coords(self.particles.x[i])
                cid = c[1] * self.nx + c[0]
                self.cell_of[i] = cid
                ti.atomic_add(self.cell_count[cid], 1)
            else:
                self.cell_of[i] = -1
        # pass 2: exclusive scan over cells (serial: there are few cells)
        self.cell_start[0] = 0
        ti.loop_config(serialize=True)
        for c in range(self.nx * self.ny):
            self.cell_start[c + 1] = self.cell_start[c] + self.cell_count[c]
            self.cell_fill[c] = self.cell_start[c]
        # pass 3: scatter particle ids into their cells' slots
        for i in self.cell_of:
            cid = self.cell_of[i]
            if cid >= 0:
                slot = ti.atomic_add(self.cell_fill[cid], 1)
                self.sorted[slot] = i
                self.sorted_x[slot] = self.particles.x[i]
        # pass 4: the neighbours within the radius of every particle whose pressure is solved
        # (a dummy has none: it only counts in the lists of others)
        r2 = self.radius * self.radius
        close2 = self.close_radius * self.close_radius
        self.overflow[None] = 0
        spare = self.max_neighbours
        for i in self.nbr_count:
            count = 0
            before = 0
            close = 0
            if takes_pressure(self.particles.kind[i]):
                xi = self.particles.x[i]
                ci = self.cell_coords(xi)
                x_first = ti.max(ci[0] - SPAN, 0)
                x_last = ti.min(ci[0] + SPAN, self.nx - 1)
                for dy in range(-SPAN, SPAN + 1):
                    cy = ci[1] + dy
                    if 0 <= cy < self.ny:
                        row = cy * self.nx
                        for s in range(self.cell_start[row + x_first], self.cell_start[row + x_last + 1]):
                            d = self.sorted_x[s] - xi
                            dd = d.dot(d)
                            j = self.sorted[s]
                            # branch-free: about half the candidates are taken, at random, so a
                            # branch on it is mispredicted half the time. Every candidate is
                            # written to the next free slot; a taken one keeps it.
                            taken = ti.cast(dd < r2, ti.i32) & ti.cast(j != i, ti.i32)
                            self.nbr[i, ti.min(count, spare)] = j
                            count += taken
                            before += taken & ti.cast(j < i, ti.i32)
                            close |= taken & ti.cast(dd < close2, ti.i32)
            if count > self.max_neighbours:
                ti.atomic_max(self.overflow[None], count)
                count = self.max_neighbours
            self.nbr_count[i] = count
            self.n_before[i] = ti.min(before, count)
            self.has_close[i] = close

    def build(self):
        """Rebuild every list; raises if a particle has more neighbours than the list holds."""
        self.build_lists()
        worst = self.overflow[None]
        if worst:
            raise NeighbourOverflow(
                f"a particle has {worst} neighbours within {self.radius:.4g} m, more than the "
                f"{self.max_neighbours} the list holds: particles are piling on top of each other")


class NeighbourOverflow(SimulationFailure):
    pass
