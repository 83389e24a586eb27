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

With ``source = "hs"`` (Khayyer & Gotoh 2009) it is the number density's rate of change at
(r*, u*), the time derivative of the density form's own quantity:

    (1/(n0 dt)) dn*_i/dt

and ``"hs_ecs"`` (Khayyer & Gotoh 2011) adds the error-compensating terms, each weighed by the
other error's size at the start of the step (superscript k), so that neither acts where the
flow is already right:

    |e^k| (1/(n0 dt)) dn^k_i/dt + |(dt/n0) dn^k_i/dt| (1/dt^2) e^k,   e^k = (n^k_i - n0)/n0

Neither takes the relaxation. The sign convention is the density form's: a particle whose
neighbourhood is compressed, or is being compressed, gets a positive source.

Solved with preconditioned conjugate gradients in kernels, warm-started from the last step's
pressure, to a relative residual <= tolerance (|b - Ap| / |b| for the per-phase driver; the same
for the SSOR-split system in the one-kernel driver). Two drivers, each with the storage it reads:
the whole solve in one serial kernel with an SSOR preconditioner (CPU, small systems:
launch-bound), on the unknowns alone and the packed lower triangle; or a parallel kernel per CG
phase with a Jacobi preconditioner (GPU, large systems), on full rows by particle.
"""

import taichi as ti

from .failures import SimulationFailure
from .interrupts import SolveStopped
from .particles import is_moving, takes_pressure

# SSOR relaxation of the one-kernel solver's preconditioner: iterations are flat between 1.3 and
# 1.6 on the dam break (21 and 19 against Jacobi's 56); the middle of that range.
SSOR_OMEGA = 1.5
# Room in L plus rows a one-kernel launch may cover (PressureSolver.iterations_per_launch): one
# CG iteration on the dam break's 336,640 particles (l0 = 0.000625 m, 11.1 M of room) took
# 10 ms on this project's 2-core machine, so a launch lasts some 20 ms and
# a machine 50x slower still hears a stop within 2 s. At 24,192 particles (l0 = 0.0025 m) that
# is 25 iterations a launch, about half a solve.
ENTRIES_PER_LAUNCH = 20_000_000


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
        self.source_form = source  # solver.pressure_source: see the module's docstring
        n = particles.n_particles
        real = particles.real
        if source == "hs_ecs":
            self.n_start = ti.field(real, n)
            self.rate_start = ti.field(real, n)
        self.unknown = ti.field(ti.i32, n)
        self.diag = ti.field(real, n)
        self.b = ti.field(real, n)
        # The per-phase driver's rows, by particle: off-diagonal entries split by column, j < i
        # from the front (n_lower of them), j > i from the back (n_upper). Couplings to
        # Dirichlet and dummy particles are not stored.
        self.off = ti.field(real, (n, cells.max_neighbours))
        self.col = ti.field(ti.i32, (n, cells.max_neighbours))
        self.n_lower = ti.field(ti.i32, n)
        self.n_upper = ti.field(ti.i32, n)
        self.r = ti.field(real, n)
        self.z = ti.field(real, n)
        self.d = ti.field(real, n)
        self.Ad = ti.field(real, n)
        # The one-kernel driver's system, numbered by unknown row (``rows`` holds their particles
        # in index order, ``row_of`` the inverse, -1 for the others): vectors of the unknowns
        # alone, and only the strict lower triangle L, rows one after another (row k's entries
        # from lower_start[k] to lower_end[k]; columns are row numbers). The upper triangle is
        # L^T, swept by scattering L's rows. Half the matrix, packed and walked in order, solved
        # 2.1x faster than full rows at the neighbour list's stride (docs/performance.md).
        self.rows = ti.field(ti.i32, n)
        self.row_of = ti.field(ti.i32, n)
        self.n_rows = ti.field(ti.i32, ())
        self.lower_start = ti.field(ti.i32, n)
        self.lower_end = ti.field(ti.i32, n)
        # Row k's room is its list's entries before it (cells.n_before), a few more than it
        # stores (dummies, the free surface). Half of all list slots: each pair of list holders
        # takes one place; a row of pairs with dummies, at a wall, takes its share of the other
        # half. assemble_lower_triangle checks.
        self.capacity = max(1, n * cells.max_neighbours // 2)
        self.lower = ti.field(real, self.capacity)
        self.lower_col = ti.field(ti.i32, self.capacity)
        self.lower_needed = ti.field(ti.i32, ())
        self.outcome = ti.Vector.field(5, ti.f64, ())
        self.k_diag = ti.field(real, n)
        self.k_w_over_diag = ti.field(real, n)  # w / diag: the sweeps multiply, not divide
        self.k_b = ti.field(real, n)
        self.k_p = ti.field(real, n)  # the warm start
        self.k_r = ti.field(real, n)
        self.k_z = ti.field(real, n)
        self.k_d = ti.field(real, n)
        self.k_t = ti.field(real, n)
        self.k_Ad = ti.field(real, n)
        self.k_xh = ti.field(real, n)  # the split system's unknown
        self.k_acc = ti.field(real, n)  # the scattered sums of a sweep with L^T; zero between sweeps
        self.sums = ti.Vector.field(3, real, ())
        self.last_iterations = 0
        self.last_residual = 0.0
        # the one-kernel driver's CG scalars between launches (iterations, b.b, r.z, r.r, beta,
        # the target r.r), and whether a solve was stopped between two of them
        self.cg_state = ti.Vector.field(6, ti.f64, ())
        self.stopped_inside = False
        self.should_stop = lambda: False  # the run's stop (Simulation.advance_to sets it)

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

    @ti.func
    def coupling(self, i, k):
        """c_ij of list pair k of particle i (0 where j carries no pressure)."""
        j = self.cells.nbr[i, k]
        c = 0.0
        if takes_pressure(self.pt.kind[j]):
            c = self.mps.pressure_laplacian_weight(i, k) / self.pair_density(i, j)
        return c

    @ti.func
    def stored(self, j, c):
        """Whether a coupling c to j enters the matrix off the diagonal: j is unknown."""
        return self.unknown[j] and c > 0

    @ti.func
    def mark_unknowns(self):
        for i in self.unknown:
            self.unknown[i] = 1 if takes_pressure(self.pt.kind[i]) and self.pt.surface[i] == 0 else 0

    @ti.func
    def source(self, i, dt):
        b = ti.cast(0.0, self.pt.real)
        if ti.static(self.source_form in ("density", "mixed")):
            b = self.relaxation / (dt * dt) * (self.pt.n[i] - self.c.n0) / self.c.n0
            if ti.static(self.source_form == "mixed"):
                b -= self.mps.velocity_divergence(i) / dt
        else:
            b = self.mps.density_rate(i)[1] / dt
            if ti.static(self.source_form == "hs_ecs"):
                error = (self.n_start[i] - self.c.n0) / self.c.n0
                rate = self.rate_start[i]
                b += ti.abs(error) * rate / dt + ti.abs(rate * dt) * error / (dt * dt)
        return b

    @ti.kernel
    def measure_start_of_step(self):
        """hs_ecs: each particle's number-density error and rate at the start of the step,
        before the explicit stage moves it (the ECS terms' step k)."""
        for i in self.pt.x:
            if takes_pressure(self.pt.kind[i]):
                n_rate = self.mps.density_rate(i)
                self.n_start[i] = n_rate[0]
                self.rate_start[i] = n_rate[1]

    def assemble(self, dt_field):
        """The system of this step, in the storage the chosen driver reads."""
        if self.one_kernel:
            self.assemble_lower_triangle(dt_field)
        else:
            self.assemble_rows(dt_field)

    @ti.kernel
    def assemble_rows(self, dt: ti.template()):
        """Full rows by particle, for the per-phase driver; rows that are not unknown read
        diag 1, b 0 and hold p = 0."""
        self.mark_unknowns()
        for i in self.unknown:
            if self.unknown[i]:
                diag = self.compressibility / (dt[None] * dt[None])
                lower = 0
                upper = 0
                last = self.cells.max_neighbours - 1
                for k in range(self.cells.nbr_count[i]):
                    c = self.coupling(i, k)
                    diag += c
                    j = self.cells.nbr[i, k]
                    if self.stored(j, c):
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
                self.b[i] = self.source(i, dt[None])
            else:
                self.diag[i] = 1.0
                self.b[i] = 0.0
                self.pt.p[i] = 0.0
                self.n_lower[i] = 0
                self.n_upper[i] = 0

    @ti.kernel
    def assemble_lower_triangle(self, dt: ti.template()):
        """The unknowns' system by row number, for the one-kernel driver: a serial pass numbers
        the rows and gives each its room in L, then L is packed row after row with the diagonal,
        the source and the warm start. Every pass is deterministic: no atomics."""
        self.mark_unknowns()
        ti.loop_config(serialize=True)
        for _ in range(1):
            m = 0
            start = 0
            for i in range(self.pt.n_particles):
                self.row_of[i] = -1
                if self.unknown[i]:
                    self.rows[m] = i
                    self.row_of[i] = m
                    self.lower_start[m] = start
                    start += self.cells.n_before[i]
                    m += 1
                else:
                    self.pt.p[i] = 0.0
            self.lower_needed[None] = start
            self.n_rows[None] = m if start <= self.capacity else 0  # solve() raises on the overflow
        for k in range(self.n_rows[None]):
            i = self.rows[k]
            diag = self.compressibility / (dt[None] * dt[None])
            e = self.lower_start[k]
            for s in range(self.cells.nbr_count[i]):
                c = self.coupling(i, s)
                diag += c
                j = self.cells.nbr[i, s]
                if j < i and self.stored(j, c):
                    self.lower[e] = -c
                    self.lower_col[e] = self.row_of[j]
                    e += 1
            self.lower_end[k] = e
            self.k_diag[k] = diag
            self.k_w_over_diag[k] = SSOR_OMEGA / diag
            self.k_b[k] = self.source(i, dt[None])
            self.k_p[k] = self.pt.p[i]
            self.k_acc[k] = 0.0

    @ti.func
    def lower_times(self, i, v: ti.template()):
        return self.partial_row_times(i, v, 0, self.n_lower[i])

    @ti.func
    def upper_times(self, i, v: ti.template()):
        end = self.cells.max_neighbours
        return self.partial_row_times(i, v, end - self.n_upper[i], end)

    @ti.func
    def partial_row_times(self, i, v: ti.template(), first, end):
        s = 0.0
        for k in range(first, end):
            s += self.off[i, k] * v[self.col[i, k]]
        return s

    @ti.func
    def row_times(self, i, v: ti.template()):
        return self.diag[i] * v[i] + self.lower_times(i, v) + self.upper_times(i, v)

    # Per-particle pieces of the per-phase driver's CG (Jacobi-preconditioned).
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

    # The one-kernel driver's sweeps, on row numbers. ``lower_sum`` gathers row k of L against
    # v in two interleaved partial sums: one running sum is a chain of dependent multiply-adds,
    # and in a serial sweep that chain's latency, not the arithmetic, sets the pace.
    @ti.func
    def lower_sum(self, k, v: ti.template()):
        s0 = 0.0
        s1 = 0.0
        e = self.lower_start[k]
        end = self.lower_end[k]
        while e + 1 < end:
            s0 += self.lower[e] * v[self.lower_col[e]]
            s1 += self.lower[e + 1] * v[self.lower_col[e + 1]]
            e += 2
        if e < end:
            s0 += self.lower[e] * v[self.lower_col[e]]
        return s0 + s1

    @ti.func
    def scatter_lower(self, k, value, acc: ti.template()):
        """acc[j] += L[k, j] value for the columns j of row k: row k's share of (L^T v)."""
        for e in range(self.lower_start[k], self.lower_end[k]):
            acc[self.lower_col[e]] += self.lower[e] * value

    @ti.func
    def forward_row(self, k, rhs, v: ti.template()):
        """Row k of v = (D/w + L)^-1 rhs, the rows before k already swept into v."""
        return (rhs - self.lower_sum(k, v)) * self.k_w_over_diag[k]

    @ti.func
    def backward_row(self, k, rhs):
        """Row k of v = (D/w + L^T)^-1 rhs, the rows after k already swept and scattered into
        k_acc (left zero); scatters row k's value on."""
        v = (rhs - self.k_acc[k]) * self.k_w_over_diag[k]
        self.k_acc[k] = 0.0
        self.scatter_lower(k, v, self.k_acc)
        return v

    # Driver 1: the whole CG inside one kernel, serial, SSOR-preconditioned. On a CPU with up to
    # ~10^4 unknowns a kernel launch costs as much as an iteration's arithmetic, so one launch per
    # solve wins; being serial it can use Gauss-Seidel sweeps (about a third of Jacobi's
    # iterations on the dam break's system), and its sums are bit-reproducible whatever the
    # thread count. Eisenstat's (1981) form: CG on the split system A^ = (D/w + L)^-1 A
    # (D/w + U)^-1, whose product is one backward and one forward sweep (A = (D/w + L) +
    # (D/w + U) + (1 - 2/w) D), so an iteration costs about one product with A instead of two.
    # The warm start enters as the correction to the last pressure; the residual tested is the
    # split system's, relative to (D/w + L)^-1 b.
    # A launch runs at most ``launch_iterations`` iterations and then leaves CG's scalars in
    # cg_state and its vectors in their fields (``resume`` = 1 goes on from them), so a signal
    # is heard between launches however large the system (solve), and a checkpoint taken there
    # holds the solve half done. The scalars keep their types across launches, so the
    # iterations are those of one launch, bit for bit.
    @ti.kernel
    def solve_in_one_kernel(self, max_iterations: ti.i32, tol: ti.f64, launch_iterations: ti.i32,
                            resume: ti.i32):
        """Leaves (iterations, r.r, b.b, entries L needed, 1 if the solve goes on) in
        ``outcome``; negative pressures are clipped to 0 as p is written (SPEC 5.4)."""
        ti.loop_config(serialize=True)
        for _ in range(1):
            n = self.n_rows[None]
            w = SSOR_OMEGA
            scale = (2.0 - w) / w / w  # N^-1 = (2 - w)/w D/w: the split system's preconditioner
            bb = 0.0
            rz = 0.0
            rr = 0.0
            target = tol * 0.0  # f64, as tol
            it = 0
            beta = 0.0  # d = z + beta d is folded into the next backward sweep's visit of row k
            if resume:
                state = self.cg_state[None]
                it = ti.cast(state[0], ti.i32)
                bb = ti.cast(state[1], self.pt.real)
                rz = ti.cast(state[2], self.pt.real)
                rr = ti.cast(state[3], self.pt.real)
                beta = ti.cast(state[4], self.pt.real)
                target = state[5]
            else:
                # L^T p into k_acc; then r = (D/w + L)^-1 (b - A p) and t = (D/w + L)^-1 b in
                # one forward pass (row k's raw residual needs only p), with z = d = N^-1 r and
                # the three dot products
                for k in range(n):
                    self.scatter_lower(k, self.k_p[k], self.k_acc)
                for k in range(n):
                    raw = self.k_b[k] - self.k_diag[k] * self.k_p[k] - self.lower_sum(k, self.k_p) - self.k_acc[k]
                    self.k_acc[k] = 0.0
                    r = self.forward_row(k, raw, self.k_r)
                    self.k_r[k] = r
                    t = self.forward_row(k, self.k_b[k], self.k_t)
                    self.k_t[k] = t
                    self.k_xh[k] = 0.0
                    z = scale * self.k_diag[k] * r
                    self.k_z[k] = z
                    self.k_d[k] = z
                    bb += t * t
                    rz += r * z
                    rr += r * r
                target = tol * tol * ti.max(bb, 1e-300)
            launched = 0
            broke = 0
            while rr > target and it < max_iterations and launched < launch_iterations:
                # t = (D/w + U)^-1 d, then Ad = t + (D/w + L)^-1 (d + (1 - 2/w) D t): the split
                # system's product, with d's update and Ad's two terms folded into the sweeps
                for q in range(n):
                    k = n - 1 - q
                    dk = self.k_z[k] + beta * self.k_d[k]
                    self.k_d[k] = dk
                    self.k_t[k] = self.backward_row(k, dk)
                dad = 0.0
                for k in range(n):
                    v = self.k_d[k] + (1.0 - 2.0 / w) * self.k_diag[k] * self.k_t[k]
                    self.k_Ad[k] = self.forward_row(k, v, self.k_Ad)
                    dad += self.k_d[k] * (self.k_Ad[k] + self.k_t[k])
                if dad <= 0:
                    broke = 1
                    break
                alpha = rz / dad
                rr = 0.0
                rz_new = 0.0
                for k in range(n):
                    self.k_xh[k] += alpha * self.k_d[k]
                    r = self.k_r[k] - alpha * (self.k_Ad[k] + self.k_t[k])
                    self.k_r[k] = r
                    rr += r * r
                    z = scale * self.k_diag[k] * r
                    self.k_z[k] = z
                    rz_new += r * z
                it += 1
                launched += 1
                beta = rz_new / rz
                rz = rz_new
            going_on = ti.cast(broke == 0 and rr > target and it < max_iterations, ti.i32)
            self.cg_state[None] = ti.Vector([it, bb, rz, rr, beta, target], ti.f64)
            if not going_on:
                # the correction (D/w + U)^-1 xh, added to the warm start row by row as it is swept
                for q in range(n):
                    k = n - 1 - q
                    self.pt.p[self.rows[k]] = ti.max(self.k_p[k] + self.backward_row(k, self.k_xh[k]), 0.0)
            self.outcome[None] = ti.Vector([it, rr, bb, self.lower_needed[None], going_on])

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
        does not reach the tolerance (relative to |b|) within max_iterations, and SolveStopped
        if ``should_stop()`` turns true between two of the one-kernel driver's launches (the
        solve's state stays in the fields: a checkpoint taken then goes on from it, and the next
        call, on this solver or one it is restored into, continues the solve)."""
        if self.one_kernel:
            resume = self.stopped_inside
            if not resume:
                self.assemble(dt_field)
            while True:
                self.solve_in_one_kernel(self.max_iterations, self.tolerance,
                                         self.iterations_per_launch(), resume)
                it, rr, bb, needed, going_on = self.outcome[None]  # one read: a vector return costs ~4x more
                if not going_on:
                    break
                resume = 1
                if self.should_stop():
                    self.stopped_inside = True
                    raise SolveStopped(f"inside the pressure solve, after {int(it)} iterations")
            self.stopped_inside = False
            it = int(it)
            if needed > self.capacity:
                raise PressureSolveError(
                    f"the pressure matrix needs {int(needed)} entries, more than the {self.capacity} "
                    f"it was given: particles are packed far denser than the lattice")
        else:
            self.assemble(dt_field)
            it, rr, bb = self.solve_with_kernel_per_phase()
        self.last_iterations = it
        self.last_residual = (rr / max(bb, 1e-300)) ** 0.5
        if self.last_residual > self.tolerance:
            raise PressureSolveError(
                f"pressure solve did not converge: relative residual {self.last_residual:.3g} "
                f"after {it} iterations (tolerance {self.tolerance:g})")
        if not self.one_kernel:  # the one-kernel driver clips as it writes p
            self.clip_negative_pressure()
        return it

    def iterations_per_launch(self):
        """CG iterations one launch may take: ENTRIES_PER_LAUNCH over the room L has (its
        capacity, an upper bound of the entries an iteration sweeps, known without reading a
        field) and the rows, so a launch stays well under the 2 s a stop may wait, at any size."""
        return max(1, ENTRIES_PER_LAUNCH // (self.capacity + self.pt.n_particles))

    def restored(self):
        """After a checkpoint's fields were put back: whether it was taken inside a solve."""
        self.stopped_inside = bool(self.outcome[None][4])


class PressureSolveError(SimulationFailure):
    pass
