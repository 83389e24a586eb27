"""The implicit pressure step (SPEC 5.4): assemble and solve the pressure Poisson equation.

    sum_j c_ij (p_i - p_j) + (alpha/dt^2) p_i = (gamma/dt^2) (n*_i - n0)/n0

on every pressure-carrying particle that is not on the free surface (free-surface particles hold
p = 0, a Dirichlet condition). ``c_ij = (2d/(lambda n0)) w(r_ij) / rho_ij`` is the discrete
div((1/rho) grad p) with the pair density rho_ij = (rho_i + rho_j)/2 between moving particles
(a fixed wall pairs with the moving particle's density), so the matrix is symmetric, and
diagonally dominant wherever a row touches the free surface. The compressibility ``alpha``
(1/Pa, Ikeda et al. 2001) makes every row strictly dominant, so also a closed body of fluid has
a unique solution. ``gamma`` is the relaxation factor of the source.

With ``source = "mixed"`` (Tanaka & Masunaga 2010) the right-hand side is

    -(1/dt) <div u*>_i + (gamma/dt^2) (n*_i - n0)/n0

The density deviation alone turns every step's number-density noise into a correction velocity
of order (noise) l0/dt, so a short step stirs the water (solver.pressure_source); the
divergence of u* asks of the step only what it can do, and the small density term keeps the
volume from drifting. n* already holds the step's compression, so the divergence counts
(1 + gamma) times against n^k's form: 1 % at the gamma that form takes (0.01).

Solved with preconditioned conjugate gradients in kernels, warm-started from the last step's
pressure, to a relative residual <= tolerance (|b - Ap| / |b| for the per-phase driver; the same
for the SSOR-split system in the one-kernel driver); the matrix rows sit next to the neighbour
list, so a product is one gather. Two drivers: the whole solve in one serial kernel
with an SSOR preconditioner (CPU, small systems: launch-bound), or a parallel kernel per CG phase
with a Jacobi preconditioner (GPU, large systems).
"""

import taichi as ti

from .failures import SimulationFailure
from .particles import DIM, is_moving, takes_pressure

# SSOR relaxation of the one-kernel solver's preconditioner: iterations are flat between 1.3 and
# 1.6 on the dam break (21 and 19 against Jacobi's 56); the middle of that range.
SSOR_OMEGA = 1.5


@ti.data_oriented
class PressureSolver:
    def __init__(self, particles, cells, mps, constants, compressibility, relaxation, tolerance,
                 max_iterations, reference_density, one_kernel, source):
        self.pt = particles
        self.cells = cells
        self.mps = mps  # its pair geometry gives the matrix's weights
        self.c = constants
        self.compressibility = float(compressibility)
        self.relaxation = float(relaxation)
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.reference_density = float(reference_density)
        self.one_kernel = bool(one_kernel)
        self.source = source  # "density" or "mixed": see the module's docstring
        n = particles.n_particles
        real = particles.real
        self.unknown = ti.field(ti.i32, n)
        self.diag = ti.field(real, n)
        # Off-diagonal row entries, split by column: j < i from the front (n_lower of them), j > i
        # from the back (n_upper), so each Gauss-Seidel sweep of the SSOR preconditioner reads
        # only its own triangle. Couplings to Dirichlet and dummy particles are not stored.
        self.off = ti.field(real, (n, cells.max_neighbours))
        self.col = ti.field(ti.i32, (n, cells.max_neighbours))
        self.n_lower = ti.field(ti.i32, n)
        self.n_upper = ti.field(ti.i32, n)
        self.b = ti.field(real, n)
        self.r = ti.field(real, n)
        self.z = ti.field(real, n)
        self.d = ti.field(real, n)
        self.Ad = ti.field(real, n)
        self.xh = ti.field(real, n)  # the one-kernel solver's split-system unknown
        self.rows = ti.field(ti.i32, n)  # the one-kernel solver's unknown rows (list_unknown_rows)
        self.t = ti.field(real, n)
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
                diag = self.compressibility * inv_dt2
                lower = 0
                upper = 0
                last = self.cells.max_neighbours - 1
                for k in range(self.cells.nbr_count[i]):
                    j = self.cells.nbr[i, k]
                    if takes_pressure(self.pt.kind[j]):
                        c = lap * self.mps.laplacian_weight(i, k) / self.pair_density(i, j)
                        diag += c
                        if self.unknown[j] and c > 0:
                            slot = lower
                            if j < i:
                                lower += 1
                            else:
                                slot = last - upper
                                upper += 1
                            self.off[i, slot] = -c
                            self.col[i, slot] = j
                self.n_lower[i] = lower
                self.n_upper[i] = upper
                self.diag[i] = diag
                b = self.relaxation * inv_dt2 * (self.pt.n[i] - self.c.n0) / self.c.n0
                if ti.static(self.source == "mixed"):
                    b -= self.mps.velocity_divergence(i) / dt[None]
                self.b[i] = b
            else:
                self.diag[i] = 1.0
                self.b[i] = 0.0
                self.pt.p[i] = 0.0
                self.n_lower[i] = 0
                self.n_upper[i] = 0

    @ti.func
    def lower_times(self, i, v: ti.template()):
        return self.partial_row_times(i, v, 0, self.n_lower[i])

    @ti.func
    def upper_times(self, i, v: ti.template()):
        end = self.cells.max_neighbours
        return self.partial_row_times(i, v, end - self.n_upper[i], end)

    @ti.func
    def partial_row_times(self, i, v: ti.template(), first, end):
        """sum of off[i, k] v[col[i, k]] over first <= k < end, in two interleaved partial sums:
        one running sum is a chain of dependent multiply-adds, and in the serial sweeps that
        chain's latency, not the arithmetic, set the pace."""
        s0 = 0.0
        s1 = 0.0
        k = first
        while k + 1 < end:
            s0 += self.off[i, k] * v[self.col[i, k]]
            s1 += self.off[i, k + 1] * v[self.col[i, k + 1]]
            k += 2
        if k < end:
            s0 += self.off[i, k] * v[self.col[i, k]]
        return s0 + s1

    @ti.func
    def row_times(self, i, v: ti.template()):
        return self.diag[i] * v[i] + self.lower_times(i, v) + self.upper_times(i, v)

    # Per-particle pieces of CG shared by both drivers below (Jacobi-preconditioned where z is
    # formed row by row).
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

    @ti.func
    def forward_row(self, i, rhs, v: ti.template()):
        """Row i of v = (D/w + L)^-1 rhs, the rows before i already swept into v."""
        return (rhs - self.lower_times(i, v)) * SSOR_OMEGA / self.diag[i]

    @ti.func
    def backward_row(self, i, rhs, v: ti.template()):
        """Row i of v = (D/w + U)^-1 rhs, the rows after i already swept into v."""
        return (rhs - self.upper_times(i, v)) * SSOR_OMEGA / self.diag[i]

    @ti.func
    def list_unknown_rows(self) -> ti.i32:
        """The unknown rows in index order into ``rows``; returns their count. The other rows
        (dummies, free surface: a third to a half of the store) hold p = 0 and stay zero in every
        vector of the split system, so the serial solve visits only these."""
        m = 0
        for i in range(self.pt.n_particles):
            if self.unknown[i]:
                self.rows[m] = i
                m += 1
        return m

    # Driver 1: the whole CG inside one kernel, serial, SSOR-preconditioned. On a CPU with up to
    # ~10^4 unknowns a kernel launch costs as much as an iteration's arithmetic, so one launch per
    # solve wins; being serial it can use Gauss-Seidel sweeps (about a third of Jacobi's
    # iterations on the dam break's system), and its sums are bit-reproducible whatever the
    # thread count. Eisenstat's (1981) form: CG on the split system A^ = (D/w + L)^-1 A
    # (D/w + U)^-1, whose product is one backward and one forward sweep (A = (D/w + L) +
    # (D/w + U) + (1 - 2/w) D), so an iteration costs about one product with A instead of two.
    # The warm start enters as the correction to the last pressure; the residual tested is the
    # split system's, relative to (D/w + L)^-1 b.
    @ti.kernel
    def solve_in_one_kernel(self, max_iterations: ti.i32, tol: ti.f64) -> ti.types.vector(3, ti.f64):
        out = ti.Vector([0.0, 0.0, 0.0])
        ti.loop_config(serialize=True)
        for _ in range(1):
            n = self.list_unknown_rows()
            w = SSOR_OMEGA
            scale = (2.0 - w) / w / w  # N^-1 = (2 - w)/w D/w: the split system's preconditioner
            # r = (D/w + L)^-1 (b - A p) and t = (D/w + L)^-1 b in one forward pass (row i's raw
            # residual needs only p), with z = d = N^-1 r and the three dot products
            bb = 0.0
            rz = 0.0
            rr = 0.0
            for k in range(n):
                i = self.rows[k]
                raw = self.b[i] - self.row_times(i, self.pt.p)
                r = self.forward_row(i, raw, self.r)
                self.r[i] = r
                t = self.forward_row(i, self.b[i], self.t)
                self.t[i] = t
                self.xh[i] = 0.0
                z = scale * self.diag[i] * r
                self.z[i] = z
                self.d[i] = z
                bb += t * t
                rz += r * z
                rr += r * r
            target = tol * tol * ti.max(bb, 1e-300)
            it = 0
            beta = 0.0  # d = z + beta d is folded into the next backward sweep's visit of row i
            while rr > target and it < max_iterations:
                # t = (D/w + U)^-1 d, then Ad = t + (D/w + L)^-1 (d + (1 - 2/w) D t): the split
                # system's product, with d's update and Ad's two terms folded into the sweeps
                for k in range(n):
                    i = self.rows[n - 1 - k]
                    di = self.z[i] + beta * self.d[i]
                    self.d[i] = di
                    self.t[i] = self.backward_row(i, di, self.t)
                dad = 0.0
                for k in range(n):
                    i = self.rows[k]
                    v = self.d[i] + (1.0 - 2.0 / w) * self.diag[i] * self.t[i]
                    self.Ad[i] = self.forward_row(i, v, self.Ad)
                    dad += self.d[i] * (self.Ad[i] + self.t[i])
                if dad <= 0:
                    break
                alpha = rz / dad
                rr = 0.0
                rz_new = 0.0
                for k in range(n):
                    i = self.rows[k]
                    self.xh[i] += alpha * self.d[i]
                    r = self.r[i] - alpha * (self.Ad[i] + self.t[i])
                    self.r[i] = r
                    rr += r * r
                    z = scale * self.diag[i] * r
                    self.z[i] = z
                    rz_new += r * z
                it += 1
                beta = rz_new / rz
                rz = rz_new
            # the correction (D/w + U)^-1 xh, added to the warm start row by row as it is swept
            for k in range(n):
                i = self.rows[n - 1 - k]
                self.t[i] = self.backward_row(i, self.xh[i], self.t)
                self.pt.p[i] += self.t[i]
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


class PressureSolveError(SimulationFailure):
    pass
