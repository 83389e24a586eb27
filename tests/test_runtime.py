"""Taichi's start-up as runtime.init makes it: a compile error still says where it is."""

import inspect

import pytest
import taichi as ti

from taichi_dem_mps import runtime


def _broken_kernel():
    @ti.kernel
    def broken():
        undefined_name_here += 1  # noqa: F821
    return broken


def _compile_error(debug):
    runtime.init("cpu", "float64", 1, debug=debug)
    try:
        with pytest.raises(ti.TaichiCompilationError) as err:
            _broken_kernel()()
    finally:
        runtime.reset()
    return str(err.value)


def test_a_compile_error_names_file_line_function_and_source():
    message = _compile_error(debug=False)
    line = inspect.getsourcelines(_broken_kernel)[1] + 3
    assert f'File "{__file__}", line {line}, in broken' in message
    assert "undefined_name_here += 1" in message
    assert "^^^" not in message  # the short form: no caret line


def test_a_debug_run_keeps_taichis_caret_under_the_error():
    message = _compile_error(debug=True)
    assert "undefined_name_here += 1" in message
    assert "^^^" in message
