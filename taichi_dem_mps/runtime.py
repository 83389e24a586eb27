"""Taichi start-up: one place that chooses the backend, precision and thread count."""

import os

import taichi as ti

from .failures import BackendMissing

ARCHES = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}
PRECISIONS = {"float32": ti.f32, "float64": ti.f64}

_current = None


def init(arch="cpu", precision="float64", threads=None, debug=False):
    """(Re)start Taichi; returns the real type fields must use.

    threads=1 makes CPU runs bit-for-bit repeatable: float atomics summed by several threads
    land in a different order every run.
    """
    global _current
    if arch not in ARCHES:
        raise ValueError(f"arch must be one of {sorted(ARCHES)}, got {arch!r}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    if threads is None and os.environ.get("TDM_THREADS"):
        threads = int(os.environ["TDM_THREADS"])
    key = (arch, precision, threads, debug)
    real = PRECISIONS[precision]
    if _current == key:
        return real
    kwargs = dict(arch=ARCHES[arch], default_fp=real, default_ip=ti.i32, debug=debug,
                  log_level=ti.WARN, offline_cache=True)
    if threads is not None and arch == "cpu":
        kwargs["cpu_max_num_threads"] = int(threads)
    ti.init(**kwargs)
    if ti.lang.impl.current_cfg().arch != ARCHES[arch] and arch != "cpu":
        ti.reset()
        raise BackendMissing(f"no {arch.upper()} device: Taichi could not start the {arch} backend on this "
                             f"machine; use --arch cpu")
    _current = key
    return real


def reset():
    """Forget fields and kernels (tests that switch precision call this through init)."""
    global _current
    if _current is not None:
        ti.reset()
    _current = None
