"""Taichi start-up: one place that chooses the backend, precision and thread count."""

import taichi as ti
from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext

from . import affinity
from .cli import ALL_THREADS, default_threads
from .failures import BackendMissing

ARCHES = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}
PRECISIONS = {"float32": ti.f32, "float64": ti.f64}

# Taichi's offline cache is cut by a quarter, least recently used first, whenever it passes its
# size limit (its defaults: 100 MiB, policy "lru", factor 0.25). This project's kernels for every
# spacing, precision and field shape the tests and scenes build, over a few revisions, filled
# that limit (99 MiB, 2,800 kernels), so a run could evict kernels the next run must compile
# again (some 3 s a build). 1 GiB (the most the setting holds is 2 GiB - 1).
OFFLINE_CACHE_BYTES = 1024 ** 3

_current = None
_started_on = None  # the backend Taichi actually runs on: "cpu", "cuda" or "vulkan"

# Taichi's front end, which runs for every kernel in every process (the offline cache is keyed on
# the IR it builds), writes for each node of the kernel's AST the message an error there would
# carry: file, line, and the source line wrapped at 80 columns with a caret line under the
# node's span. That caret text took 0.3 s of the 2 s to a warm dam break's first step (1.62-1.71
# s without it against 1.92-2.19 s, four interleaved pairs, one thread). A compile error still
# names the file, line, function and source line (tests/test_runtime.py); debug runs keep
# Taichi's own text, and so does a Taichi other than the 1.7 whose context this reads.
_full_pos_info = ASTTransformerContext.get_pos_info
SHORT_POS_INFO_TAICHI = (1, 7)


def _short_pos_info(ctx, node):
    return (f'File "{ctx.file}", line {node.lineno + ctx.lineno_offset}, in {ctx.func.func.__name__}:\n'
            f"{ctx.src[node.lineno - 1]}\n")


def init(arch="cpu", precision="float64", threads=None, debug=False):
    """(Re)start Taichi; returns the real type fields must use.

    threads=1 makes CPU runs bit-for-bit repeatable: float atomics summed by several threads
    land in a different order every run. Such a run keeps to one core (affinity.py), which
    Taichi's pool, started here, inherits.
    """
    global _current, _started_on
    if arch not in ARCHES and arch != "auto":
        raise ValueError(f"arch must be auto or one of {sorted(ARCHES)}, got {arch!r}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    if threads is None:
        threads = default_threads()
    key = (arch, precision, threads, debug)
    real = PRECISIONS[precision]
    if _current == key:
        return real
    on_cpu = arch in ("cpu", "auto")
    if threads == 1 and on_cpu:
        affinity.pin()
    else:
        affinity.unpin()
    asked = auto_choices() if arch == "auto" else ARCHES[arch]
    kwargs = dict(arch=asked, default_fp=real, default_ip=ti.i32, debug=debug,
                  log_level=ti.WARN, offline_cache=True,
                  offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES)
    if threads != ALL_THREADS and on_cpu:
        kwargs["cpu_max_num_threads"] = int(threads)
    short = not debug and tuple(ti.__version__[:2]) == SHORT_POS_INFO_TAICHI
    ASTTransformerContext.get_pos_info = _short_pos_info if short else _full_pos_info
    ti.init(**kwargs)
    # Taichi falls back to the CPU by itself, with only a warning: ask it what it started
    got = ti.lang.impl.current_cfg().arch
    started = next((name for name, a in ARCHES.items() if a == got and name != "cpu"), "cpu")
    if arch not in ("cpu", "auto") and started != arch:
        ti.reset()
        raise BackendMissing(f"no {arch.upper()} device: Taichi could not start the {arch} backend on this "
                             f"machine; use --arch cpu (or --arch auto: the best there is)")
    _current, _started_on = key, started
    return real


def auto_choices():
    """--arch auto: the backends Taichi is to try in order, falling back to the CPU by itself.
    CUDA first (Taichi finds whether it has a device); then Vulkan, but only on a GPU: a
    software Vulkan (lavapipe, on this project's machines) ran the dam break at l0 = 0.01 m 47x
    slower than the CPU backend (9.0 against 425 steps/s, float32, two threads: bench mps
    --arch vulkan / cpu --duration 0.1)."""
    from .vulkan import vulkan_gpu_count
    return [ti.cuda] + ([ti.vulkan] if vulkan_gpu_count() else [])


def started_on():
    """The backend Taichi runs on now ("cpu", "cuda", "vulkan"; None before init): what
    --arch auto got, and the record of any run."""
    return _started_on


def reset():
    """Forget fields and kernels (tests that switch precision call this through init)."""
    global _current, _started_on
    if _current is not None:
        ti.reset()
    _current = _started_on = None
