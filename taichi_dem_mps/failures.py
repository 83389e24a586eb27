"""Ways a run can fail after a valid scene was read; each says what happened and why it likely did."""


class SimulationFailure(RuntimeError):
    """The run cannot go on; the message names the step, time, particles and likely cause."""


class BackendMissing(RuntimeError):
    """The --arch asked for has no device here. Taichi falls back to the CPU on its own, with
    only a warning, and the run's record would then name a device it never used. Defined here,
    not beside Taichi's start-up, so that a command line can catch it without importing Taichi."""
