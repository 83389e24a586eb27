"""A sandbox driver that plays until it is stopped (tests/test_sandbox.py's signal test): it
writes SANDBOX_OUT/playing once the window has drawn its first frames, then yields for ever."""

import os
from pathlib import Path


def drive(app):
    for _ in range(5):
        yield
    (Path(os.environ["SANDBOX_OUT"]) / "playing").touch()
    while True:
        yield
