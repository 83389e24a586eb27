"""The implicit pressure step (SPEC 5.4): assemble and solve the pressure Poisson equation.

    sum_j c_ij (p_i - p_j) + (alpha/dt^2) p_i = (gamma/dt^2) (n*_i - n0)/n0

on every pressure-carrying particle that is not on the free surface (free-surface particles hold
p = 0, a Dirichlet condition). ``c_ij = (2d/(lambda n0)) w(r_ij) / rho_ij`` is the discrete
div((1/rho) grad p) with the pair density rho_ij = (rho_i + rho_j)/2 between moving particles
(a fixed wall pairs with the moving particle's density), so the matrix is symmetric, and
diagonally dominant wherever a row touches the free surface. The compressibility ``alpha``
(1/Pa, Ikeda et al. 2001) makes every row strictly dominant, so also a closed body of fluid has
a unique solution. ``gamma`` is the relaxation factor of the source.

Solved with Jacobi-preconditioned conjugate gradients in kernels, warm-started from the last
step's pressure, to a relative residual |b - Ap| <= tolerance |b|; the matrix rows sit next to the
neighbour list, so a product is one gather. Two drivers: the whole solve in one serial kernel
(CPU, small systems: launch-bound) or a parallel kernel per CG phase (GPU, large systems).
"""

import taichi as ti

from .mps import weight
from .particles import DIM, is_moving, takes_pressure


@ti.data_oriented
class PressureSolver:
    def __init__(self, particles, cells, constants, compressibility, relaxation, tolerance,
                 max_iterations, reference_density, one_kernel):
        self.pt = particles
        self.cells = cells
        self.c = constants
        self.compressibility = float(compressibility)
        self.relaxation = float(relaxation)
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.reference_density = float(reference_density)
        self.one_kernel = bool(one_kernel)
        n = particles.n_particles
        real = particles.real
        self.unknown = ti.field(ti.i32, n)
        self.diag = ti.field(real, n)
        self.off = ti.field(real, (n, cells.max_neighbours))
        self.b = ti.field(real, n)
        self.r = ti.field(real, n)
        self.z = ti.field(real, n)
        self.d = ti.field(real, n)
        self.Ad = ti.field(real, n)
        self.sums = ti.Vector.field(3, real, ())
        self.last_iterations = 0
        self.last_residual = 0.0

    @ti.func
    def pair_density(self, i, j):
        rho = self.reference_density
        mi = is_moving(self.pt.kind[i])
        mj = is_moving(self.pt.kind[j])
        if mi and mj:
            rho = 0.5 * (self.pt.rho[i] + self.pt.rho[j])
        elif mi:
            rho = self.pt.rho[i]
        elif mj:
            rho = self.pt.rho[j]
        return rho

    @ti.kernel
    def assemble(self, dt: ti.template()):
        for i in self.unknown:
            self.unknown[i] = 1 if takes_pressure(self.pt.kind[i]) and self.pt.surface[i] == 0 else 0
        lap = 2.0 * DIM / (self.c.lam * self.c.n0_lap)
        inv_dt2 = 1.0 / (dt[None] * dt[None])
        for i in self.unknown:
            if self.unknown[i]:
                xi = self.pt.x[i]
                diag = self.compressibility * inv_dt2
                for k in range(self.cells.nbr_count[i]):
                    j = self.cells.nbr[i, k]
                    c = 0.0
                    if takes_pressure(self.pt.kind[j]):
                        c = lap * weight((self.pt.x[j] - xi).norm(), self.c.re_lap) / self.pair_density(i, j)
                    diag += c
                    self.off[i, k] = -c if self.unknown[j] else 0.0
                self.diag[i] = diag
                self.b[i] = self.relaxation * inv_dt2 * (self.pt.n[i] - self.c.n0) / self.c.n0
            else:
                self.diag[i] = 1.0
                self.b[i] = 0.0
                self.pt.p[i] = 0.0

    @ti.func
    def row_times(self, i, v: ti.template()):
        s = self.diag[i] * v[i]
        if self.unknown[i]:
            for k in range(self.cells.nbr_count[i]):
                s += self.off[i, k] * v[self.cells.nbr[i, k]]
        return s

    # Per-particle pieces of Jacobi-preconditioned CG, shared by both drivers below.
    @ti.func
    def start_row(self, i):
        """r = b - A p, z = M^-1 r, d = z; returns (r.z, r.r) of the row."""
        r = self.b[i] - self.row_times(i, self.pt.p)
        self.r[i] = r
        z = r / self.diag[i]
        self.z[i] = z
        self.d[i] = z
        return ti.Vector([r * z, r * r])

    @ti.func
    def product_row(self, i):
        ad = self.row_times(i, self.d)
        self.Ad[i] = ad
        return self.d[i] * ad

    @ti.func
    def advance_row(self, i, alpha):
        """p += alpha d, r -= alpha Ad, z = M^-1 r; returns (r.z, r.r) of the row."""
        self.pt.p[i] += alpha * self.d[i]
        r = self.r[i] - alpha * self.Ad[i]
        self.r[i] = r
        z = r / self.diag[i]
        self.z[i] = z
        return ti.Vector([r * z, r * r])

    # Driver 1: the whole CG inside one kernel, serial. On a CPU with up to ~10^4 unknowns a
    # kernel launch costs as much as an iteration's arithmetic, so one launch per solve wins;
    # serial sums are also bit-reproducible whatever the thread count.
    @ti.kernel
    def solve_in_one_kernel(self, max_iterations: ti.i32, tol: ti.f64) -> ti.types.vector(3, ti.f64):
        out = ti.Vector([0.0, 0.0, 0.0])
        ti.loop_config(serialize=True)
        for _ in range(1):
            bb = 0.0
            sums = ti.Vector([0.0, 0.0])
            for i in range(self.pt.n_particles):
                bb += self.b[i] * self.b[i]
                sums += self.start_row(i)
            rz = sums[0]
            rr = sums[1]
            target = tol * tol * ti.max(bb, 1e-300)
            it = 0
            while rr > target and it < max_iterations:
                dad = 0.0
                for i in range(self.pt.n_particles):
                    dad += self.product_row(i)
                if dad <= 0:
                    break
                alpha = rz / dad
                sums = ti.Vector([0.0, 0.0])
                for i in range(self.pt.n_particles):
                    sums += self.advance_row(i, alpha)
                it += 1
                rr = sums[1]
                if rr > target:
                    beta = sums[0] / rz
                    rz = sums[0]
                    for i in range(self.pt.n_particles):
                        self.d[i] = self.z[i] + beta * self.d[i]
            out = ti.Vector([it, rr, bb])
        return out

    # Driver 2: one parallel kernel per CG phase, for GPUs and large particle counts.
    @ti.kernel
    def start_iteration(self) -> ti.types.vector(3, ti.f64):
        """Returns (r.z, r.r, b.b)."""
        self.sums[None] = ti.Vector([0.0, 0.0, 0.0])
        for i in self.r:
            rz_rr = self.start_row(i)
            self.sums[None] += ti.Vector([rz_rr[0], rz_rr[1], self.b[i] * self.b[i]])
        return self.sums[None]

    @ti.kernel
    def apply_matrix(self) -> ti.f64:
        s = 0.0
        for i in self.d:
            s += self.product_row(i)
        return s

    @ti.kernel
    def step_solution(self, alpha: ti.f64) -> ti.types.vector(2, ti.f64):
        s = ti.Vector([0.0, 0.0])
        for i in self.r:
            s += self.advance_row(i, alpha)
        return s

    @ti.kernel
    def update_direction(self, beta: ti.f64):
        for i in self.d:
            self.d[i] = self.z[i] + beta * self.d[i]

    def solve_with_kernel_per_phase(self):
        rz, rr, bb = self.start_iteration()
        target = self.tolerance ** 2 * max(bb, 1e-300)
        it = 0
        while rr > target and it < self.max_iterations:
            dad = self.apply_matrix()
            if dad <= 0:
                break
            rz_new, rr = self.step_solution(rz / dad)
            it += 1
            if rr > target:
                self.update_direction(rz_new / rz)
                rz = rz_new
        return it, rr, bb

    @ti.kernel
    def clip_negative_pressure(self):
        for i in self.pt.p:
            self.pt.p[i] = ti.max(self.pt.p[i], 0.0)

    def solve(self, dt_field):
        """Assemble and solve; returns the iteration count. Raises PressureSolveError if CG
        does not reach the tolerance (relative to |b|) within max_iterations."""
        self.assemble(dt_field)
        if self.one_kernel:
            it, rr, bb = self.solve_in_one_kernel(self.max_iterations, self.tolerance)
            it = int(it)
        else:
            it, rr, bb = self.solve_with_kernel_per_phase()
        self.last_iterations = it
        self.last_residual = (rr / max(bb, 1e-300)) ** 0.5
        if self.last_residual > self.tolerance:
            raise PressureSolveError(
                f"pressure solve did not converge: relative residual {self.last_residual:.3g} "
                f"after {it} iterations (tolerance {self.tolerance:g})")
        self.clip_negative_pressure()
        return it


class PressureSolveError(RuntimeError):
    pass
