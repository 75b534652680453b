"""The Rerun view of a live run (``--rerun``, ``--rerun-save FILE.rrd``, ``depthfix view``; needs ``depthfix[live]``).

:class:`RerunSink` sends the layout of :func:`~depthfix.live.rerunlayout.live_blueprint`
(a blueprint, once: at the first evaluated frame, which shows where the
fixture is to frame it, or at the end when none was evaluated) and logs, on
the timeline ``frame`` (the loop's frame position) and ``time`` (the
source's timestamp, when it has one):

``camera/image``
    The colour image (JPEG-compressed), with ``camera/image/markers`` (the
    detected markers, green) and ``camera/image/marker_ids`` (each id beside
    its marker, outside the fixture), ``camera/image/fixture`` (the backplate
    and window, orange, and the bundle's marker squares, magenta, reprojected
    with the registered pose), ``camera/image/features`` (each feature's
    outline as the pose sees it, in the feature's colour; every
    ``outline_every`` frames, as it costs a ray cast of the whole image) and
    ``camera/image/feature_labels`` (white, placed so that no two overlap,
    with a leader line in the feature's colour when moved off the feature).
``camera/depth``
    The raw depth (``EncodedDepthImage``, 16-bit PNG, turbo over a range fixed at the first
    evaluated frame), with ``camera/depth/legend`` in mm.
``camera/error``
    The signed error at each cropped point's pixel, errors.ply's diverging
    map saturating at +-2 mm; pattern pixels without depth black; with
    ``camera/error/legend``.
``camera/temporal_sigma``
    The per-pixel temporal sigma over the window (viridis), on the frames
    it is computed (from the third evaluated frame), with its legend.
``fixture/reference``, ``fixture/cloud``, ``fixture/camera``
    The reference mesh (static), the cropped registered points coloured by
    signed error, the registered camera's pose and pinhole; fixture frame, mm.
``metrics/by_feature/<metric>/<label>``
    ``rmse_mm``, ``bias_mm``, ``density_px_per_mm2``, ``completeness`` of
    each feature, one series a feature named by its label.
``metrics/total/<metric>``
    ``rmse_mm``, ``bias_mm``, ``density_px_per_mm2``, ``completeness``,
    ``fill_rate``, ``registration_rms_mm`` and ``temporal_sigma_mm``.
``log``
    A refused frame's reason.
``metrics/resolution/lateral_resolution_mm``, ``resolution/mtf``
    On a Siemens star: the lateral resolution over time, and the frame's
    modulation M against radius r (mm) as a 2D line strip
    (``metrics.resolution.mtf``), in a pane of their own.

``--rerun-save`` writes the stream into a temporary file beside the target
and moves it into place when the run ends, so the ``.rrd`` is whole (it
passes ``rerun rrd verify``) or absent.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.atomic import check_target, make_parents, remove_made
from depthfix.errors import DepthfixError
from depthfix.evaluator.errorsply import ERROR_COLOUR_LIMIT_MM
from depthfix.images import encode_png
from depthfix.live.loop import LiveContext, LiveFrame, LiveRun, LiveSummary, Sink
from depthfix.live.rerunlayout import (
    BY_FEATURE,
    TOTALS,
    colormap_rgb,
    feature_color,
    label_box,
    legend_points,
    live_blueprint,
    place_labels,
)

__all__ = ["METRICS", "RerunSink", "rerun_module"]

METRICS = ("rmse_mm", "bias_mm", "density_px_per_mm2", "completeness")
"""The metrics logged as time series, in total and per feature."""

_MARKER_RGB = (40, 200, 40)
_ID_RGB = (140, 255, 140)  # the ids' text, light enough on the viewer's dark label background
_LABEL_RGB = (255, 255, 255)
_REPROJ_RGB = (255, 0, 255)
_OUTLINE_RGB = (255, 200, 0)
_NO_DATA_RGB = (0, 0, 0)
_BACKGROUND_RGB = (70, 70, 70)
_ERROR_LIMIT_MM = ERROR_COLOUR_LIMIT_MM  # errors.ply's saturation
_FONT_FRACTION = 1 / 9  # a label's height with padding: this share of the framed region's height (measured on
# the viewer's screenshot of the 1800 x 1000 layout: the label's box is 20 screen px of a 360 px high pane)


def rerun_module(what: str = "--rerun and --rerun-save need") -> Any:
    """``rerun`` (rerun-sdk), or a :class:`DepthfixError` naming the extra (``what``: who needs it)."""
    try:
        import rerun
    except ImportError:
        raise DepthfixError(f"{what} rerun-sdk", hint="pip install 'depthfix[live]'") from None
    return rerun


def _square(corners: np.ndarray) -> np.ndarray:
    c = np.asarray(corners, dtype=float).reshape(-1, 2)
    return np.vstack((c, c[:1]))


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    step = (hi - lo) / (n - 1)
    return lo + step * np.arange(n)


class RerunSink(Sink):
    """Log a live run to Rerun (see the module docstring).

    Parameters
    ----------
    save : path, optional
        Write an ``.rrd`` file here instead of streaming to a viewer.
    force : bool
        Replace an existing ``save`` file.
    inputs : tuple of path
        The recording and the bundle, which ``save`` must not lie in.
    spawn : bool
        Without ``save``: start a viewer (``rerun``) and stream to it.
    jpeg_quality : int
        Of the logged colour images.
    outline_every : int
        Ray-cast the feature outlines every this many evaluated frames.
    extra_views : sequence
        More ``rerun.blueprint`` views for the layout (a caller's hook).
    flag : str
        The option that named ``save``, for its error messages.
    """

    def __init__(self, save: str | Path | None = None, *, force: bool = False,
                 inputs: tuple[str | Path, ...] = (), spawn: bool = True, jpeg_quality: int = 80,
                 outline_every: int = 15, extra_views: tuple[Any, ...] = (), flag: str = "--rerun-save") -> None:
        self.rr = rerun_module("depthfix view needs" if flag == "--save" else "--rerun and --rerun-save need")
        self.save = Path(save) if save is not None else None
        if self.save is not None:
            if self.save.suffix != ".rrd":
                raise DepthfixError(f"{flag} {self.save}: Rerun files end in .rrd",
                                    hint=f"name it {self.save.with_suffix('.rrd').name}")
            check_target(self.save, force, inputs)
        self.force = force
        self.inputs = inputs
        self.spawn = spawn
        self.jpeg_quality = int(jpeg_quality)
        self.outline_every = int(outline_every)
        self.extra_views = tuple(extra_views)
        self.rec: Any = None
        self._tmp: Path | None = None
        self._made: list[Path] = []
        self.written: list[Path] = []
        self._evaluated = 0
        self.bounds: tuple[float, float, float, float] | None = None
        self.depth_range_mm: tuple[float, float] | None = None
        self.sigma_max_mm: float | None = None
        self._id_boxes: list[tuple[float, float, float, float]] = []
        self._sent = False

    def _blueprint(self) -> None:
        """Send the layout, once (a viewer opening a file keeps the first it finds)."""
        import rerun.blueprint as rrb

        labels = [f.label for f in self.context.bundle.features]
        star: tuple[Any, ...] = ()
        if any(f.kind == "siemens-star" for f in self.context.bundle.features):  # the MTF's own pane
            lateral = rrb.TimeSeriesView(origin="metrics/resolution", name="lateral resolution (mm)")
            star = (rrb.Horizontal(lateral, rrb.Spatial2DView(origin="resolution",
                                                              name="M(r): modulation against radius (mm)")),)
        self.rec.send_blueprint(live_blueprint(rrb, labels, self.bounds, self.extra_views + star))
        self._sent = True

    def start(self, context: LiveContext) -> None:
        """Open the recording stream, log the reference mesh and name the series (the layout follows)."""
        rr = self.rr
        self.context = context
        self.rec = rr.RecordingStream("depthfix-live")
        if self.save is not None:
            check_target(self.save, self.force, self.inputs)
            self._made = make_parents(self.save)
            self._tmp = self.save.with_name(f".{self.save.name}.{os.getpid()}.tmp")
            try:
                self.rec.save(self._tmp)
            except Exception as exc:  # the SDK's RuntimeError names no errno: say which file and why
                self._discard()
                raise DepthfixError(f"cannot write {self.save}: the Rerun SDK could not open it ({exc})",
                                    hint="choose a --rerun-save file in a folder you can write to") from None
        elif self.spawn:
            self.rec.spawn()
        mesh = context.bundle.reference
        self.rec.log("fixture", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        self.rec.log("fixture/reference", rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                                                    triangle_indices=np.asarray(mesh.faces, np.uint32),
                                                    albedo_factor=(200, 200, 200, 90)), static=True)
        for metric, _ in BY_FEATURE:
            for i, f in enumerate(context.bundle.features):
                self.rec.log(f"metrics/by_feature/{metric}/{f.label}",
                             rr.SeriesLines(names=f.label, colors=feature_color(i)), static=True)
        for metric, title in TOTALS:
            self.rec.log(f"metrics/total/{metric}", rr.SeriesLines(names=title), static=True)

    # -- the first evaluated frame fixes the framing and the depth range ----------------------------------
    def _project(self, result: Any, points_fixture_mm: np.ndarray) -> np.ndarray:
        return self.context.intrinsics.project(result.pose.to_camera(points_fixture_mm))  # through the lens model

    def _plate_px(self, result: Any) -> list[np.ndarray]:
        b = self.context.bundle
        z = b.front_z_mm
        params = b.meta.get("parameters", {})
        w, h = float(params.get("plate_width_mm", 0)) / 2, float(params.get("plate_height_mm", 0)) / 2
        (wx0, wy0), (wx1, wy1) = b.window_mm
        out = [_square(self._project(result, np.array([[wx0, wy0, z], [wx1, wy0, z], [wx1, wy1, z],
                                                       [wx0, wy1, z]])))]
        if w > 0 and h > 0:
            out.append(_square(self._project(result, np.array([[-w, -h, z], [w, -h, z], [w, h, z], [-w, h, z]]))))
        return out

    def _frame_the_fixture(self, item: LiveFrame) -> None:
        """Bounds of the image panes, the depth legend's range; resend the layout framed."""
        r = item.result
        assert r is not None
        pts = np.vstack([*self._plate_px(r), *(self._project(r, m.corners_mm) for m in self.context.bundle.markers)])
        (x0, y0), (x1, y1) = pts.min(axis=0), pts.max(axis=0)
        pad = 0.12 * max(x1 - x0, y1 - y0)
        self.font_px = (y1 - y0 + 2 * pad) * _FONT_FRACTION
        self.legend_x = x1 + pad
        self.bounds = (x0 - pad, y0 - pad, x1 + pad + 5 * self.font_px, y1 + pad)
        self.legend_y = (y0, y1)
        scale = self.context.intrinsics.depth_scale * 1000.0
        k = self.context.intrinsics
        u0, v0 = np.clip(np.floor([x0, y0]).astype(int), 0, None)
        u1, v1 = min(int(np.ceil(x1)) + 1, k.width), min(int(np.ceil(y1)) + 1, k.height)
        raw = item.frame.depth[v0:v1, u0:u1].ravel()  # the fixture's region: plate, features, window
        mm = raw[raw > 0].astype(float) * scale
        lo, hi = (np.percentile(mm, [2, 98]) if mm.size else (0.0, 1000.0))
        lo = float(np.floor(lo / 10) * 10)
        self.depth_range_mm = (lo, lo + float(np.ceil((hi - lo) / 40) * 40))  # legend steps of a multiple of 10 mm
        self._blueprint()
        dlo, dhi = self.depth_range_mm
        ticks = _nice_ticks(dlo, dhi)
        self._legend("camera/depth/legend", legend_points(ticks, (ticks - dlo) / (dhi - dlo), "turbo",
                                                          self.legend_x, *self.legend_y, "mm"))
        from depthfix.evaluator.errorsply import diverging_colors

        ticks = np.linspace(_ERROR_LIMIT_MM, -_ERROR_LIMIT_MM, 5)
        self._legend("camera/error/legend", legend_points(ticks, (), None, self.legend_x, *self.legend_y, "mm",
                                                          rgb=diverging_colors(ticks, _ERROR_LIMIT_MM)))

    def _legend(self, path: str, legend: dict[str, Any]) -> None:
        """A legend: coloured swatches, and beside each its value in white (static)."""
        rr = self.rr
        self.rec.log(path, rr.Points2D(legend["positions"], colors=legend["colors"], radii=self.font_px / 3),
                     static=True)
        widest = max(legend["labels"], key=len)
        box = label_box(0.0, 0.0, widest, self.font_px)
        self.rec.log(f"{path}/values", rr.Points2D(legend["positions"] + [box[2] + self.font_px / 3, 0.0],
                                                   labels=legend["labels"], colors=(255, 255, 255), radii=0.5,
                                                   show_labels=True), static=True)

    # -- overlays ------------------------------------------------------------------------------------------
    def _overlays(self, result: Any) -> None:
        """Markers with their ids beside them; backplate, window and marker squares reprojected with the pose."""
        rr, b = self.rr, self.context.bundle
        markers = result.tracking.detection.markers
        self.rec.log("camera/image/markers", rr.LineStrips2D([_square(m.corners_px) for m in markers],
                                                             colors=[_MARKER_RGB] * len(markers)))
        centre = self._project(result, np.array([[0.0, 0.0, b.front_z_mm]]))[0]
        positions, ids, self._id_boxes = [], [], []
        for m in markers:
            c = np.asarray(m.corners_px, float).reshape(-1, 2)
            mid = c.mean(axis=0)
            away = (mid - centre) / max(float(np.linalg.norm(mid - centre)), 1e-9)
            reach = float(np.max(np.abs((c - mid) @ away))) + self.font_px
            p = mid + away * reach
            positions.append(p)
            ids.append(str(m.id))
            self._id_boxes.append(label_box(p[0], p[1], str(m.id), self.font_px))
        self.rec.log("camera/image/marker_ids", rr.Points2D(np.array(positions).reshape(-1, 2), labels=ids,
                                                            colors=_ID_RGB, radii=1.0, show_labels=True))
        outline = self._plate_px(result)
        squares = [_square(self._project(result, m.corners_mm)) for m in b.markers]
        self.rec.log("camera/image/fixture", rr.LineStrips2D(
            outline + squares, colors=[_OUTLINE_RGB] * len(outline) + [_REPROJ_RGB] * len(squares)))

    def _feature_outlines(self, result: Any) -> None:
        """Each feature's outline as the registered camera sees it (a ray cast of the whole image), labelled."""
        import cv2

        from depthfix.raycast import render_depth

        b, k = self.context.bundle, self.context.intrinsics
        _, face = render_depth(b.reference, k, result.pose)
        labels = np.where(face >= 0, b.face_labels[np.maximum(face, 0)], -1)
        strips, colors, anchors, names, label_colors = [], [], [], [], []
        for i, spec in enumerate(b.features):
            mask = (labels == spec.face_label).astype(np.uint8)
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for cnt in contours:
                strips.append(_square(cnt.reshape(-1, 2).astype(float)))
                colors.append(feature_color(i))
            if contours:
                big = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(float)
                anchors.append((float(big[:, 0].mean()), float(big[:, 1].mean())))
                names.append(spec.label)
                label_colors.append(feature_color(i))
        placed = place_labels(anchors, names, self.font_px, taken=self._id_boxes)
        leaders = [np.array([a, p]) for a, p in zip(anchors, placed, strict=True) if a != p]
        self.rec.log("camera/image/features", self.rr.LineStrips2D(
            strips + leaders, colors=colors + [label_colors[i] for i, (a, p) in enumerate(zip(anchors, placed,
                                                                                             strict=True)) if a != p]))
        self.rec.log("camera/image/feature_labels", self.rr.Points2D(  # white text: the outline carries the colour
            np.array(placed).reshape(-1, 2), labels=names, colors=_LABEL_RGB, radii=1.0, show_labels=True))

    # -- images ----------------------------------------------------------------------------------------------
    def _error_image(self, item: LiveFrame) -> np.ndarray:
        """(h, w, 3) uint8: the signed error at each point's pixel (black: a pattern pixel without depth)."""
        from depthfix.evaluator.errorsply import diverging_colors

        r = item.result
        assert r is not None
        k = self.context.intrinsics
        img = np.empty((k.height, k.width, 3), np.uint8)
        img[:] = _BACKGROUND_RGB
        if len(r.expected_uv):
            img[r.expected_uv[:, 1], r.expected_uv[:, 0]] = _NO_DATA_RGB
        if len(r.points_mm):
            uv = np.rint(self._project(r, r.points_mm)).astype(np.int64)
            inside = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < k.width) & (uv[:, 1] < k.height)
            img[uv[inside, 1], uv[inside, 0]] = diverging_colors(r.signed_mm[inside], _ERROR_LIMIT_MM)
        return img

    def _sigma_image(self, run: LiveRun, item: LiveFrame) -> None:
        """Log the window's per-pixel temporal sigma as an image with its legend (fixed range)."""
        rr, k, tn = self.rr, self.context.intrinsics, item.temporal
        assert tn is not None
        uv = run.window.uv
        sigma = np.asarray(tn.sigma_mm, float).ravel()
        if len(sigma) != len(uv):
            return
        if self.sigma_max_mm is None:
            finite = sigma[np.isfinite(sigma)]
            p95 = float(np.percentile(finite, 95)) if finite.size else 1.0
            self.sigma_max_mm = float(max(0.4, np.ceil(p95 / 0.4) * 0.4))  # legend steps of a multiple of 0.1 mm
            ticks = _nice_ticks(self.sigma_max_mm, 0.0)
            self._legend("camera/temporal_sigma/legend", legend_points(ticks, ticks / self.sigma_max_mm, "viridis",
                                                                       self.legend_x, *self.legend_y, "mm"))
        img = np.empty((k.height, k.width, 3), np.uint8)
        img[:] = _BACKGROUND_RGB
        ok = np.isfinite(sigma)
        img[uv[~ok, 1], uv[~ok, 0]] = _NO_DATA_RGB
        img[uv[ok, 1], uv[ok, 0]] = colormap_rgb(sigma[ok] / self.sigma_max_mm, "viridis")
        self.rec.log("camera/temporal_sigma", rr.EncodedImage(contents=encode_png(img), media_type="image/png"))

    def frame(self, item: LiveFrame, run: LiveRun) -> None:
        """Log the frame's images, overlays, cloud and metrics."""
        from depthfix.evaluator.errorsply import diverging_colors

        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=item.position)
        if item.frame.timestamp_s is not None:
            rec.set_time("time", duration=float(item.frame.timestamp_s))
        rec.log("camera/image", rr.Image(item.frame.color).compress(jpeg_quality=self.jpeg_quality))
        r = item.result
        if r is None:
            assert item.refused is not None
            rec.log("log", rr.TextLog(f"frame {item.position} refused: {item.refused.reason}", level="WARN"))
            return
        self._evaluated += 1
        if self.depth_range_mm is None:
            self._frame_the_fixture(item)
        k = self.context.intrinsics
        scale = k.depth_scale * 1000.0
        rec.log("camera/depth", rr.EncodedDepthImage(encode_png(item.frame.depth), media_type="image/png",
                                                     meter=1.0 / k.depth_scale, colormap="turbo",
                                                     depth_range=[x / scale for x in self.depth_range_mm]))
        rec.log("camera/error", rr.EncodedImage(contents=encode_png(self._error_image(item)), media_type="image/png"))
        if item.temporal is not None:
            self._sigma_image(run, item)
        self._overlays(r)
        if (self._evaluated - 1) % self.outline_every == 0:
            self._feature_outlines(r)
        pose = r.pose
        rec.log("fixture/camera", rr.Transform3D(translation=pose.camera_center_mm,
                                                 mat3x3=pose.R_camera_from_fixture.T))
        rec.log("fixture/camera", rr.Pinhole(image_from_camera=k.matrix, resolution=[k.width, k.height],
                                             image_plane_distance=50.0))
        rec.log("fixture/cloud", rr.Points3D(r.points_mm.astype(np.float32),
                                             colors=diverging_colors(r.signed_mm, _ERROR_LIMIT_MM), radii=0.25))
        self._metrics(item)

    def _metrics(self, item: LiveFrame) -> None:
        r = item.result
        assert r is not None
        for name in METRICS:
            self._scalar(f"metrics/total/{name}", r.totals.get(name))
            for f in r.metrics["features"]:
                self._scalar(f"metrics/by_feature/{name}/{f['label']}", f.get(name))
        self._scalar("metrics/total/fill_rate", item.fill_rate)
        self._scalar("metrics/total/registration_rms_mm", r.registration_json()["rms_mm"])
        if item.temporal is not None:
            self._scalar("metrics/total/temporal_sigma_mm", item.temporal.noise_median_mm)
        res = r.metrics.get("resolution")
        if res is not None:
            self._resolution(res)

    def _resolution(self, res: dict[str, Any]) -> None:
        """A Siemens star's lateral resolution over time, and this frame's M(r) as a curve."""
        self._scalar("metrics/resolution/lateral_resolution_mm", res.get("lateral_resolution_mm"))
        mtf = res.get("mtf") or []
        if mtf:
            curve = np.array([[m["radius_mm"], m["modulation"]] for m in mtf], dtype=np.float32)
            self.rec.log("resolution/mtf", self.rr.LineStrips2D([curve], labels=["M(r), r in mm"]))

    def _scalar(self, path: str, value: float | None) -> None:
        if value is not None and np.isfinite(value):
            self.rec.log(path, self.rr.Scalars(float(value)))

    def _discard(self) -> None:
        """Remove the temporary ``.rrd`` and the folders made for it."""
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None
        remove_made(self._made)
        self._made = []

    def close(self, summary: LiveSummary, interrupted: bool) -> None:
        """Flush the stream; move a saved ``.rrd`` into place."""
        if self.rec is None:
            return
        if not self._sent:  # no frame was evaluated: the layout, unframed
            self._blueprint()
        rec, self.rec = self.rec, None
        try:
            rec.flush()
            rec.disconnect()
        except BaseException:
            self._discard()
            raise
        if self._tmp is not None:
            assert self.save is not None
            if summary.frames == 0 and not interrupted:  # the run failed before a frame: nothing is written
                self._discard()
                return
            if self.save.exists() and not self.force:  # appeared meanwhile: never replaced without --force
                self._discard()
                raise DepthfixError(f"{self.save} appeared while depthfix live ran; the Rerun file was not written")
            os.replace(self._tmp, self.save)
            self._tmp = None
            self.written.append(self.save)
