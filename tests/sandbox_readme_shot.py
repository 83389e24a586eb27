"""Makes renders/sandbox.png, the README's picture of the sandbox (not a test):

    xvfb-run -a -s "-screen 0 1280x1024x24" python -m taichi_dem_mps.sandbox dam_break \
        --script tests/sandbox_readme_shot.py

Cobbles and gravel dropped by the clicks' code path over the dam-break surge, shot as they land.
"""

from pathlib import Path

import taichi as ti

SHOT = Path(__file__).resolve().parent.parent / "renders" / "sandbox.png"
DROPS = ((ti.ui.LMB, (0.45, 0.30)), (ti.ui.RMB, (0.55, 0.40)), (ti.ui.LMB, (0.65, 0.25)),
         (ti.ui.RMB, (0.75, 0.35)), (ti.ui.LMB, (0.85, 0.45)))


def drive(app):
    for _ in range(50):
        yield
    for button, at in DROPS:
        app.click(button, tuple(app.view.to_window(at)))
    while app.sim.t < 0.42:
        yield
    app.request_screenshot(SHOT)
    yield
