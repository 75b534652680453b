"""The Rerun view of a live run (``--rerun``, ``--rerun-save FILE.rrd``; needs ``depthfix[live]``).

:class:`RerunSink` logs, on the timeline ``frame`` (the loop's frame
position) and ``time`` (the source's timestamp, when it has one):

``camera/image``
    The colour image (JPEG-compressed), with ``camera/image/markers`` (the
    detected markers, green), ``camera/image/fixture`` (the backplate and
    window, orange, and the bundle's marker squares, magenta, reprojected
    with the registered pose) and ``camera/image/features`` (each feature's
    outline as the pose sees it, blue; every ``outline_every`` frames, as it
    costs a ray cast of the whole image).
``fixture/reference``
    The reference mesh in the fixture frame, mm, logged once (static).
``fixture/cloud``
    The cropped, registered points in the fixture frame, coloured by signed
    error (errors.ply's diverging map, saturating at +-2 mm).
``fixture/camera``
    The registered camera's pose and pinhole in the fixture frame.
``metrics/...``
    Time series: ``metrics/total/rmse_mm``, ``bias_mm``,
    ``density_px_per_mm2``, ``completeness``; the same per feature
    (``metrics/cyl-r1/rmse_mm``); ``metrics/fill_rate``,
    ``metrics/registration_rms_mm``, ``metrics/temporal_sigma_mm`` (when
    computed); on a Siemens star ``metrics/resolution/lateral_resolution_mm``.
    A refused frame logs its reason to ``log``.
``resolution/mtf``
    On a Siemens star, the frame's modulation M against radius r (mm), a
    2D line strip (``metrics.resolution.mtf``).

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
from depthfix.live.loop import LiveContext, LiveFrame, LiveRun, LiveSummary, Sink

__all__ = ["METRICS", "RerunSink", "rerun_module"]

METRICS = ("rmse_mm", "bias_mm", "density_px_per_mm2", "completeness")
"""The metrics logged as time series, in total and per feature."""

_MARKER_RGB = (40, 200, 40)
_REPROJ_RGB = (255, 0, 255)
_OUTLINE_RGB = (255, 200, 0)
_FEATURE_RGB = (0, 160, 255)
_ERROR_LIMIT_MM = 2.0  # the colour map's saturation, as the report's error map and errors.ply


def rerun_module() -> Any:
    """``rerun`` (rerun-sdk), or a :class:`DepthfixError` naming the extra."""
    try:
        import rerun
    except ImportError:
        raise DepthfixError("--rerun and --rerun-save need rerun-sdk", hint="pip install 'depthfix[live]'") from None
    return rerun


def _square(corners: np.ndarray) -> np.ndarray:
    c = np.asarray(corners, dtype=float).reshape(-1, 2)
    return np.vstack((c, c[:1]))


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
    """

    def __init__(self, save: str | Path | None = None, *, force: bool = False,
                 inputs: tuple[str | Path, ...] = (), spawn: bool = True, jpeg_quality: int = 80,
                 outline_every: int = 15) -> None:
        self.rr = rerun_module()
        self.save = Path(save) if save is not None else None
        if self.save is not None:
            if self.save.suffix != ".rrd":
                raise DepthfixError(f"--rerun-save {self.save}: Rerun files end in .rrd",
                                    hint=f"name it {self.save.with_suffix('.rrd').name}")
            check_target(self.save, force, inputs)
        self.force = force
        self.inputs = inputs
        self.spawn = spawn
        self.jpeg_quality = int(jpeg_quality)
        self.outline_every = int(outline_every)
        self.rec: Any = None
        self._tmp: Path | None = None
        self._made: list[Path] = []
        self.written: list[Path] = []
        self._evaluated = 0

    def start(self, context: LiveContext) -> None:
        """Open the recording stream and log the reference mesh."""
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

    def _outlines(self, result: Any) -> None:
        """Backplate, window and marker squares reprojected with the pose (cheap: a few projected points)."""
        rr, b, k, pose = self.rr, self.context.bundle, self.context.intrinsics, result.pose

        def project(points_fixture_mm: np.ndarray) -> np.ndarray:
            return k.project(pose.to_camera(points_fixture_mm))  # through the lens model

        z = b.front_z_mm
        params = b.meta.get("parameters", {})
        w, h = float(params.get("plate_width_mm", 0)) / 2, float(params.get("plate_height_mm", 0)) / 2
        (wx0, wy0), (wx1, wy1) = b.window_mm
        outline = [_square(project(np.array([[wx0, wy0, z], [wx1, wy0, z], [wx1, wy1, z], [wx0, wy1, z]])))]
        if w > 0 and h > 0:
            outline.append(_square(project(np.array([[-w, -h, z], [w, -h, z], [w, h, z], [-w, h, z]]))))
        squares = [_square(project(m.corners_mm)) for m in b.markers]
        self.rec.log("camera/image/fixture", rr.LineStrips2D(
            outline + squares, colors=[_OUTLINE_RGB] * len(outline) + [_REPROJ_RGB] * len(squares)))

    def _feature_outlines(self, result: Any) -> None:
        """Each feature's outline as the registered camera sees it (a ray cast of the whole image)."""
        import cv2

        from depthfix.raycast import render_depth

        b, k = self.context.bundle, self.context.intrinsics
        _, face = render_depth(b.reference, k, result.pose)
        labels = np.where(face >= 0, b.face_labels[np.maximum(face, 0)], -1)
        strips, names = [], []
        for spec in b.features:
            mask = (labels == spec.face_label).astype(np.uint8)
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for cnt in contours:
                strips.append(_square(cnt.reshape(-1, 2).astype(float)))
                names.append(spec.label)
        self.rec.log("camera/image/features", self.rr.LineStrips2D(strips, colors=[_FEATURE_RGB] * len(strips),
                                                                   labels=names))

    def frame(self, item: LiveFrame, run: LiveRun) -> None:
        """Log the frame's image, overlays, cloud and metrics."""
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
        markers = r.tracking.detection.markers
        rec.log("camera/image/markers", rr.LineStrips2D([_square(m.corners_px) for m in markers],
                                                        colors=[_MARKER_RGB] * len(markers),
                                                        labels=[str(m.id) for m in markers]))
        self._outlines(r)
        if (self._evaluated - 1) % self.outline_every == 0:
            self._feature_outlines(r)
        pose = r.pose
        k = self.context.intrinsics
        rec.log("fixture/camera", rr.Transform3D(translation=pose.camera_center_mm,
                                                 mat3x3=pose.R_camera_from_fixture.T))
        rec.log("fixture/camera", rr.Pinhole(image_from_camera=k.matrix, resolution=[k.width, k.height],
                                             image_plane_distance=50.0))
        rec.log("fixture/cloud", rr.Points3D(r.points_mm.astype(np.float32),
                                             colors=diverging_colors(r.signed_mm, _ERROR_LIMIT_MM), radii=0.25))
        for name in METRICS:
            self._scalar(f"metrics/total/{name}", r.totals.get(name))
        for f in r.metrics["features"]:
            for name in METRICS:
                self._scalar(f"metrics/{f['label']}/{name}", f.get(name))
        self._scalar("metrics/fill_rate", item.fill_rate)
        self._scalar("metrics/registration_rms_mm", r.registration["rms_mm"])
        if item.temporal is not None:
            self._scalar("metrics/temporal_sigma_mm", item.temporal.noise_median_mm)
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
