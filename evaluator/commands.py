"""``depthfix evaluate`` and ``depthfix detect``: thin layers over the library."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from depthfix.evaluator.options import EvaluateOptions

__all__ = ["EVALUATION_FLAGS", "add_evaluation_options", "evaluation_options", "format_metrology", "format_summary",
           "register"]

EVALUATION_FLAGS = {"register": "--register", "allow_mismatch": "--allow-mismatch", "max_rmse_mm": "--max-rmse",
                    "min_density_px_per_mm2": "--min-density"}
"""Library parameters of :class:`~depthfix.evaluator.options.EvaluateOptions` whose flag the CLI cannot
find from the argparse destination (``--register`` is stored as ``register_method``)."""


def add_evaluation_options(p: argparse.ArgumentParser) -> None:
    """The options of an evaluation (``evaluate`` and ``evaluate-batch`` share them).

    The values are checked by :class:`~depthfix.evaluator.options.EvaluateOptions`
    (build it with :func:`evaluation_options`), whose errors name the flags.
    """
    p.add_argument("--corners", default="default", metavar="METHOD",
                   help="3D corners: a plane fit per marker (default), one plane through all the markers "
                        "(joint: better with noisy stereo depth), or the published +-3 px average (paper)")
    p.add_argument("--register", default="umeyama", dest="register_method", metavar="METHOD",
                   help="pose from the 3D corners (umeyama, default) or from colour alone (pnp)")
    p.add_argument("--tolerance", type=float, metavar="MM", help="inlier tolerance t, mm (default 2)")
    p.add_argument("--crop-tolerance", type=float, metavar="MM",
                   help="growth of the pattern box, 0 to 25 mm (default 3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the plane fits' RANSAC, 0 or more (default 0)")
    p.add_argument("--allow-mismatch", action="store_true",
                   help="evaluate even when the capture does not look like the bundle's pattern (a wrong "
                        "--fixture is refused otherwise); recorded in result.json")
    p.add_argument("--as-built", action="append", default=[], dest="as_built", metavar="[FIXTURE=]FILE.toml",
                   help="caliper or CMM values of the print (diameters, plate angles, sphere spacings, sticker "
                        "offsets) that the size, spacing and angle errors use instead of the nominal ones; "
                        "repeat for several fixtures (FIXTURE= or the file's fixture key picks the bundle)")
    p.add_argument("--reference", action="append", default=[], metavar="[FIXTURE=]SCAN",
                   help="a metrology scan (.stl or .ply) of the printed part: registered to the nominal part by "
                        "ICP (refused above 0.5 mm RMS), then distances are measured to it; repeat for several "
                        "fixtures")
    p.set_defaults(param_flags=EVALUATION_FLAGS)


def evaluation_options(args: argparse.Namespace) -> EvaluateOptions:
    """The :class:`~depthfix.evaluator.options.EvaluateOptions` of the flags :func:`add_evaluation_options` adds."""
    from depthfix.evaluator.options import EvaluateOptions

    return EvaluateOptions(corners=args.corners, register=args.register_method, tolerance_mm=args.tolerance,
                           crop_tolerance_mm=args.crop_tolerance, seed=args.seed, allow_mismatch=args.allow_mismatch,
                           as_built=tuple(args.as_built), reference=tuple(args.reference))


def register(subparsers: Any) -> None:
    """Add the evaluator's subcommands to the ``depthfix`` parser."""
    p = subparsers.add_parser(
        "evaluate", help="measure a capture against its fixture bundle",
        description="Register a capture to its fixture with the ArUco markers, crop it to the test pattern "
                    "and report RMSE, density, completeness and more, in total and per feature; absolute "
                    "accuracy under a colour-only pose, the RealSense Depth Quality Tool's plane metrics and "
                    "VDI/VDE 2634-2 fits per feature; for a sequence, every frame, the temporal noise and the "
                    "temporal-median frame (docs/metrics.md defines every figure).")
    p.add_argument("capture", metavar="CAPTURE",
                   help="capture folder (color.png, depth.png, intrinsics.json), sequence folder (capture.json, "
                        "frames/) or the published layout (a .ply beside an image of the same name and "
                        "camera_matrix.json)")
    p.add_argument("--fixture", required=True, metavar="BUNDLE", help="the bundle folder written by depthfix generate")
    p.add_argument("--out", metavar="DIR", help="write result.json and errors.ply into this new folder")
    p.add_argument("--json", action="store_true", help="print result.json instead of the summary table")
    add_evaluation_options(p)
    p.add_argument("--depth-scale", type=float, metavar="S",
                   help="capture folder: metres per depth unit (overrides intrinsics.json); "
                        "published layout: PLY units per mm (default 0.001, a cloud in metres)")
    p.add_argument("--frame", type=int, metavar="K",
                   help="sequence capture: evaluate frame K alone (without it: every frame, their temporal noise "
                        "and the temporal-median frame)")
    p.add_argument("--image", metavar="IMAGE", help="published layout: the colour/IR image")
    p.add_argument("--intrinsics", metavar="JSON", help="published layout: camera_matrix.json")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--max-rmse", type=float, metavar="MM",
                   help="pass only with the headline rmse_mm at most this, mm (a sequence: the median over its "
                        "frames); prints the verdict and exits 1 on a fail")
    p.add_argument("--min-density", type=float, metavar="D",
                   help="pass only with the headline density_px_per_mm2 at least this, 1/mm² (points within t "
                        "per mm²); exits 1 on a fail")
    p.set_defaults(func=_evaluate, one_blas_thread=True, hard_exit=True)  # one BLAS thread (depthfix.threadpools)

    d = subparsers.add_parser(
        "detect", help="detect a fixture's markers in an image and print a PnP pose as JSON",
        description="Detect the bundle's ArUco markers and print their corners and a colour-only pose.")
    d.add_argument("image", metavar="IMAGE", help="colour, grayscale or IR image")
    d.add_argument("--fixture", required=True, metavar="BUNDLE", help="the bundle folder")
    d.add_argument("--intrinsics", required=True, metavar="JSON",
                   help="intrinsics.json or the published camera_matrix.json")
    d.set_defaults(func=_detect)


def _evaluate(args: argparse.Namespace) -> int:
    from depthfix.atomic import check_target
    from depthfix.evaluator.pipeline import evaluate, load
    from depthfix.evaluator.references.loading import check_reference_options, reference_files
    from depthfix.evaluator.result import input_paths, write_result
    from depthfix.evaluator.verdict import Acceptance

    acceptance = Acceptance(max_rmse_mm=args.max_rmse, min_density_px_per_mm2=args.min_density)  # before the work
    opts = evaluation_options(args)
    inputs = load(args.capture, args.fixture, depth_scale=args.depth_scale, image=args.image,
                  intrinsics=args.intrinsics, frame=args.frame)
    check_reference_options(opts, [inputs.bundle.name])
    if args.out:  # before the work: never an input, inside an input's folder, or an existing folder
        refs = reference_files(opts, inputs.bundle.name).values()
        check_target(args.out, args.force, input_paths(inputs.files.values(), refs))
    result = evaluate(inputs, options=opts, progress=not args.quiet)
    verdict = acceptance.judge(result.totals) if acceptance.given else None
    if verdict is not None:
        result.data["verdict"] = verdict.to_json()
    if args.out:
        write_result(result, args.out, force=args.force)
    if args.json:
        print(json.dumps(result.data, indent=2, sort_keys=True))
    else:
        print(format_summary(result.data))
        if args.out:
            extra = (f", {args.out}/temporal_sigma_um.png (16-bit µm) and {args.out}/temporal_sigma.png (its "
                     "picture)") if result.sequence is not None and result.sequence.sigma_mm is not None else ""
            print(f"\nwrote {args.out}/result.json, {args.out}/errors.ply{extra}")
    if verdict is None:
        return 0
    if not args.json:
        print(f"\nverdict: {verdict.describe()}")
    return 0 if verdict.passed else 1


def _detect(args: argparse.Namespace) -> int:
    from pathlib import Path

    from depthfix.bundle import load_bundle
    from depthfix.camera import load_intrinsics
    from depthfix.capture import read_image
    from depthfix.evaluator.markers import detect_markers
    from depthfix.evaluator.registration import pnp_pose

    image = read_image(Path(args.image))
    intr = load_intrinsics(args.intrinsics, width=image.shape[1], height=image.shape[0])
    if (intr.width, intr.height) != (image.shape[1], image.shape[0]):
        from depthfix.errors import DepthfixError

        raise DepthfixError(f"intrinsics say {intr.width}x{intr.height} but {args.image} is "
                            f"{image.shape[1]}x{image.shape[0]}")
    bundle = load_bundle(args.fixture)
    det = detect_markers(image, bundle, intrinsics=intr)
    pose, reproj = pnp_pose(det, bundle, intr)
    front = [0.0, 0.0, bundle.front_z_mm]
    out = det.to_json()
    out.update({
        "fixture": bundle.name,
        "R": pose.R_camera_from_fixture.tolist(),
        "t_mm": pose.t_camera_from_fixture_mm.tolist(),
        "distance_mm": pose.distance_mm(front),
        "viewing_angle_deg": pose.viewing_angle_deg(front),
        "reprojection_rms_px": float((reproj**2).mean() ** 0.5),
        "reprojection_px": [round(float(r), 4) for r in reproj],
    })
    print(json.dumps(out, indent=2))
    return 0


def _width(spec: str) -> int:
    """The width a format spec starts with (``7.3f``, ``7d``: 7; ``.2f``: 0)."""
    digits = spec[:len(spec) - len(spec.lstrip("0123456789"))]
    return int(digits) if digits else 0


def _fmt(v: Any, spec: str) -> str:
    return "-".rjust(_width(spec)) if v is None else format(v, spec)


def format_summary(data: dict[str, Any]) -> str:
    """A readable summary table of a ``result.json`` dict."""
    reg = data["registration"]
    tot = data["metrics"]["totals"]
    lines = [
        f"fixture {data['fixture']}: corners {data['parameters']['corners']}, register {reg['method']}, "
        f"t = {data['parameters']['tolerance_mm']:g} mm",
        f"markers used {', '.join(map(str, reg['markers_used']))}"
        + (f"; missing {', '.join(map(str, reg['markers_missing']))}" if reg["markers_missing"] else "")
        + (f"; ignored stray {', '.join(map(str, reg['stray_ids']))}" if reg["stray_ids"] else ""),
        f"registration rms {_fmt(reg['rms_mm'], '.3f')} mm, reprojection {_fmt(reg['reprojection_rms_px'], '.2f')} px,"
        f" camera {_fmt(reg['distance_mm'], '.1f')} mm away at {_fmt(reg['viewing_angle_deg'], '.1f')} deg",
    ]
    if "truth" in data:
        lines.append(f"pose error vs truth: {data['truth']['pose_error_mm']:.4f} mm, "
                     f"{data['truth']['pose_error_deg']:.4f} deg")
    for note in data.get("notes", []):
        lines.append(f"note: {note}")
    from depthfix.evaluator.catalog import cli_columns

    columns = [(c.cli_column, c.name, c.cli_format) for c in cli_columns()]  # the catalog's Metric.cli_column
    head = f"{'feature':<18} {'kind':<9} " + " ".join(f"{h:>{_width(f)}}" for h, _, f in columns)
    lines += ["", head, "-" * len(head)]

    def row(label: str, kind: str, m: dict[str, Any]) -> str:
        return f"{label:<18} {kind:<9} " + " ".join(_fmt(m.get(key), f) for _, key, f in columns)

    for f in data["metrics"]["features"]:
        lines.append(row(f["label"], f["kind"], f))
    other = data["metrics"]["other"]
    if other["points"]:
        lines.append(row("(other faces)", "", other))
    lines.append("-" * len(head))
    lines.append(row("total", "", tot))
    from depthfix.evaluator import catalog

    lines.append(f"(mm; density in {catalog.metric('density_px_per_mm2').unit}: points within t per mm² of "
                 "camera-facing pattern; completeness = points within t / pixels expected)")
    lines += format_metrology(data)
    return "\n".join(lines)


def _figure(value: float, metric: Any) -> str:
    """A value with its unit; signed quantities (best at zero) carry their sign."""
    if metric.unit == "count":
        return f"{value:g}"
    if metric.unit == "fraction":
        return f"{value:.3f}"
    return f"{value:+.4g} {metric.unit}" if metric.direction == "absmin" else f"{value:.4g} {metric.unit}"


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def format_metrology(data: dict[str, Any]) -> list[str]:
    """The compact extra section of the summary: the registry's capture-level groups and each feature's fit.

    Every name, unit and the group order come from :mod:`depthfix.evaluator.catalog`; a group
    without a value in ``data`` is left out.
    """
    from depthfix.evaluator import catalog

    lines: list[str] = []
    groups = ("per_frame", "systematic", "temporal", "absolute", "dqt", "spacing", "resolved")
    for group in groups:
        found = [(m, catalog.value_of(data, m.name)) for m in catalog.metrics(group=group, level="capture")]
        found = [(m, v) for m, v in found if v is not None]
        if found:
            label = {"dqt": "dqt backplate", "per_frame": "per frame (median)",
                     "systematic": "systematic (temporal-median frame, temporal noise averaged away)"}.get(group, group)
            lines.append(f"{label}: " + ", ".join(f"{m.name.split('.', 1)[1]} {_figure(v, m)}"
                                                  for m, v in found))
    fits = catalog.metrics(group="fit")
    rows = []
    system = data["metrics"].get("systematic")
    for f in data["metrics"].get("features", []):
        fit = f.get("fit")
        if not isinstance(fit, dict):
            continue
        label = str(f["label"])
        if fit.get("status") != "ok":
            rows.append(f"  {label:<18} {fit.get('status')}: {'; '.join(map(str, fit.get('notes', [])))}")
            continue
        figures = [(m, _number(fit.get(m.name.split(".", 1)[1]))) for m in fits if m.unit != "count"]
        rows.append(f"  {label:<18} " + ", ".join(f"{m.name.split('.', 1)[1]} {_figure(v, m)}"
                                               for m, v in figures if v is not None))
    if rows:
        lines += ["fits (VDI/VDE 2634-2 style; reference values nominal unless an as-built file gave them"
                  + ("; each figure's median over the frames" if isinstance(system, dict) else "") + "):", *rows]
    seq = data.get("sequence")
    if isinstance(seq, dict):
        failed = len(seq.get("failed", []))
        what = ("each figure's median over the frames, what one frame gives"
                if isinstance(system, dict) else "the temporal-median frame's (an older result)")
        lines.insert(0, f"sequence: {seq.get('frames')} frames, {seq.get('evaluated')} evaluated"
                        + (f", {failed} failed" if failed else "") + f"; the metrics above are {what}")
    return ["", *lines] if lines else []
