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
    "D415": "reproduces (`window`, the demo): the lowest RMSE on every fixture, spheres its hardest; Table I's "
            "RMSE within 13 % (1.54, 2.66, 2.28 mm against 1.77, 2.69, 2.23); Table II: horizontal 3.07 mm (3.43), "
            "RMSE 2.00× (1.94×), density 1.77× (2.15×) lower; not: density, 0.54 to 0.98 of the paper's",
    "D435": "reproduces: RMSE within 19 % (1.63, 3.36, 3.33 mm against 2.00, 4.15, 2.86), between the D415's and "
            "the ZED Mini's; not: spheres clearly its hardest (1 % above the 60° plate; the paper 45 %), density "
            "(0.24 to 0.42 of the paper's: fx 640 allows 1.10 points/mm² at full fill, the paper has 1.37)",
    "ZEDM": "reproduces: the highest RMSE and density on every fixture, plates +13 %, spheres -30 %; not: "
            "cylinders (2.07 mm against 3.19, -35 %: more error moves points beyond the 2 mm density tolerance and "
            "costs it the highest density), spheres clearly its hardest (1 % above plates), density (0.46 to 0.68 "
            "of the paper's)",
}
"""What each paper preset reproduces of the paper's Tables I and II, and what not (README; tests/test_cameras.py)."""
