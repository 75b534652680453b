"""The paper presets' calibration against the paper's Tables I and II: the sources of the ``window`` figures.

The measurements behind them are in the README's table of causes (issue 23);
:data:`PAPER_FIT` is the last column of :func:`~depthfix.simulator.cameras.camera_table`.
"""

from __future__ import annotations

__all__ = ["D4_WINDOW_NOTES", "PAPER_FIT"]

D4_WINDOW_NOTES = (
    "The `window` noise model's figures: window 7 px (the D4 ASIC's census window is not published; calibrated "
    "against the paper's Table I); left-right check 1 px (OpenCV's disp12MaxDiff, as the sgbm model); weak fraction "
    "0.3 (windows that see no projector dot: exp(-rho 49) gives 0.5 with the sgbm model's approximate 20000 dots, "
    "0.3 with 1.8 times their density) and weak sigma 0.9 px: calibrated against the paper's Table I; feature "
    "spacing 90 px: calibrated against the paper's Table II (horizontal over vertical cylinders). Measured causes in "
    "the README.")
"""The D400 presets' note on their ``window`` figures (one ASIC, the same figures)."""

PAPER_FIT: dict[str, str] = {
    "D415": "reproduces (`window`, the demo): the lowest RMSE on every fixture, spheres its hardest, Table I's "
            "RMSE within 15 % and Table II's ratios (RMSE 2.0×, density 1.8×); not: density, 0.53 to 0.97 of the "
            "paper's",
    "D435": "reproduces: RMSE within 25 %, between the D415's and the ZED Mini's; not: spheres its hardest (the "
            "60° plate is worse), density (fx 640 allows 1.10 points/mm² at full fill, the paper has 1.37)",
    "ZEDM": "reproduces: the highest RMSE and density on every fixture, plates and spheres within 35 %; not: "
            "cylinders (35 to 40 % low), spheres its hardest (plates as hard)",
}
"""What each paper preset reproduces of the paper's Tables I and II, and what not (README; tests/test_cameras.py)."""
