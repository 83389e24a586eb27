"""Fluid kept out of the walls as drawn.

The MPS wall (wall and dummy particles in the pressure solve, and the collision model) holds
fluid back at the wall row, but a fluid particle trapped between the wall and a clast resting on
it has nowhere to go and can be pressed into the wall: in the DEM benchmark's box (bench.py) a
water particle under a landed cobble crept through the wall's four layers at 1 m/s and left the
tank at 4.4 m/s. This stage puts a water or sediment-fluid particle whose centre has gone more
than l0 behind a face (past the wall row: a flat wall's row has its centres l0/2 behind the face)
back on that face, and takes away its velocity into the wall. On a slope the wall row is a
lattice staircase whose notches reach behind the drawn face, and sediment resting in them sits
up to 0.54 l0 behind it (measured in sediment_fluid_cobbles; an l0/2 depth put 47 resting
particles back 339 times in 2 s); l0 leaves them alone.

Inside is the winding number over the walls' edges (geometry.edges_of orders every polygon
counter-clockwise), so any polygon works; the face is the nearest edge.
"""

import taichi as ti

from .particles import is_fluid


@ti.data_oriented
class WallGuard:
    def __init__(self, particles, walls, l0):
        """walls: the solver's segments.WallSegments."""
        self.pt = particles
        self.walls = walls
        self.depth = float(l0)
        self.pushed = ti.field(ti.i32, ())  # particles put back so far, for the run's summary

    @ti.kernel
    def push_back(self):
        for i in self.pt.x:
            kind = self.pt.kind[i]
            if is_fluid(kind):
                x = self.pt.x[i]
                winding = 0
                for g in range(self.walls.n):
                    winding += self.walls.crossing(x, g)
                # the nearest face only for the few inside: its distances cost most of the stage
                if winding != 0:
                    nearest = ti.math.inf
                    face = x
                    for g in range(self.walls.n):
                        d, _, q = self.walls.gap(x, g)
                        if ti.abs(d) < nearest:
                            nearest = ti.abs(d)
                            face = q
                    if nearest > self.depth:
                        out = (face - x) / nearest  # from inside the wall to its face: outwards
                        self.pt.x[i] = face
                        into = self.pt.v[i].dot(out)
                        if into < 0.0:
                            self.pt.v[i] -= into * out
                        ti.atomic_add(self.pushed[None], 1)
