"""Ways a run can fail after a valid scene was read; each says what happened and why it likely did."""


class SimulationFailure(RuntimeError):
    """The run cannot go on; the message names the step, time, particles and likely cause."""
