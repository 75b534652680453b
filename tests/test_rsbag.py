"""RealSense recordings read with rosbags alone: the committed 2.57.7 ``.bag`` files and 2.59 ``.db3`` ones.

The oracles are the closed-form scenes of ``tests/rs_recordings.py`` that
librealsense itself wrote into the files, and plane geometry.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rs_recordings as rsr

from depthfix.errors import DepthfixError
from depthfix.sources import rsbag, rsfile
from depthfix.sources.pairing import Arrival, Pairer

DATA = Path(__file__).parent / "data"
RAW_BAG = DATA / "rs-2.57.7-raw.bag"
PLANE_BAG = DATA / "rs-2.57.7-plane.bag"
FLOAT32_REL = 6e-8  # float32 keeps 24 bits: half an ulp relative
QUANTUM = 0.5  # depth units: rounding a raw value


def test_bag_raw_frames_come_back_bit_for_bit_with_float32_intrinsics_and_depth_scale():
    depths, colors = rsr.raw_frames(5)
    with rsbag.open_recording(RAW_BAG) as src:
        frames = list(src.frames())
        k = src.intrinsics
        dropped = list(src.dropped)
        info = src.info
    assert [f.index for f in frames] == [1, 2, 3, 4]
    for f in frames:
        np.testing.assert_array_equal(f.depth, depths[f.index - 1])
        np.testing.assert_array_equal(f.color, colors[f.index - 1])
    spec = rsr.RAW_SPEC
    np.testing.assert_allclose([k.fx, k.fy, k.ppx, k.ppy], np.float32([spec.fx, spec.fy, spec.ppx, spec.ppy]),
                               rtol=FLOAT32_REL)
    assert k.depth_scale == pytest.approx(rsr.RAW_UNITS, rel=FLOAT32_REL)
    # frame 5 was recorded with timestamp 0 on both streams: both frames are dropped, with that reason
    assert [(d.index, d.reason.split(":")[0]) for d in dropped] == [(5, "timestamp 0"), (5, "timestamp 0")]
    assert info.options["Stereo Module"]["laser_power"] == 210.0
    assert info.options["Stereo Module"]["visual_preset"] == 3.0
    assert info.device["serial"] == rsr.DEVICE["serial"] and info.device["firmware"] == rsr.DEVICE["firmware"]
    assert info.alignment["method"].startswith("none")


def test_bag_image_messages_carry_four_bytes_more_than_the_message():
    from rosbags.highlevel import AnyReader

    with AnyReader([RAW_BAG]) as r:
        conn = next(c for c in r.connections if c.topic.endswith("Depth_0/image/data"))
        _, _, raw = next(iter(r.messages(connections=[conn])))
        with pytest.raises(Exception, match="size mismatch"):
            r.deserialize(raw, conn.msgtype)
        msg = r.typestore.deserialize_ros1(bytes(raw[:-4]), conn.msgtype)
    assert (msg.width, msg.height, msg.encoding) == (64, 48, "mono16")


def test_plane_aligned_without_pyrealsense2_matches_the_plane_seen_from_colour():
    with rsbag.open_recording(PLANE_BAG) as src:
        frames = list(src.frames())
        scale = src.intrinsics.depth_scale
    assert scale == pytest.approx(rsr.PLANE_UNITS, rel=FLOAT32_REL)
    flat, tilted = (f.depth.astype(float) for f in frames)
    expect = [rsr.plane_in_color(p) / rsr.PLANE_UNITS for p in rsr.PLANES]
    ok = flat > 0
    assert ok.mean() > 0.9
    # a plane of constant depth-camera z: exact wherever valid, whatever the extrinsic (to rounding: half a unit
    # in the recorded depth, half in the result)
    np.testing.assert_allclose(flat[ok], expect[0][ok], atol=2 * QUANTUM)
    # a tilted plane: rs.align fills each depth pixel's footprint and keeps the nearest, so a colour pixel gets a
    # depth up to about one pixel away; bound by the plane's depth change across one pixel
    gx = np.abs(np.diff(expect[1], axis=1)).max()
    gy = np.abs(np.diff(expect[1], axis=0)).max()
    ok = tilted > 0
    assert np.abs(tilted[ok] - expect[1][ok]).max() <= 2 * (gx + gy) + 2 * QUANTUM


def test_nearest_alignment_is_exact_on_the_tilted_plane_too():
    """alignment="nearest": each colour pixel gets its sample's tangent plane on its own ray, in 0.1 mm."""
    with rsbag.RosbagRealSenseSource(PLANE_BAG, alignment="nearest") as src:
        frames = list(src.frames())
        unit = src.intrinsics.depth_scale
        info = src.info
    assert unit == pytest.approx(min(1e-4, rsr.PLANE_UNITS), rel=FLOAT32_REL)
    assert info.alignment["method"] == "nearest"
    for f, plane in zip(frames, rsr.PLANES, strict=True):
        got = f.depth.astype(float) * unit
        expect = rsr.plane_in_color(plane)
        ok = got > 0
        assert ok.mean() > 0.8
        # the recorded depth's rounding (half a unit) and the neighbours' in the slope, then ours
        np.testing.assert_allclose(got[ok], expect[ok], atol=1.5 * rsr.PLANE_UNITS)


def test_pairer_pairs_by_timestamp_and_frame_number_and_reports_the_rest():
    p = Pairer(period_ms=33.3)
    out = []
    # the pipeline's quirk: depth k+1 before colour k; colour numbers offset from depth numbers
    for a in [Arrival("depth", 1, 1000.0, "d1"), Arrival("depth", 2, 1033.3, "d2"), Arrival("color", 101, 1000.0, "c1"),
              Arrival("depth", 3, 1066.6, "d3"), Arrival("color", 102, 1033.3, "c2"),
              Arrival("color", 104, 1099.9, "c4"), Arrival("depth", 5, 1133.2, "d5")]:
        out += [(d.payload, c.payload) for d, c in p.add(a)]
    p.finish()
    assert out == [("d1", "c1"), ("d2", "c2")]
    assert sorted(u.arrival.payload for u in p.dropped) == ["c4", "d3", "d5"]


def test_sniff_and_refusals(tmp_path):
    with pytest.raises(DepthfixError, match="needs pyrealsense2"):
        rsbag.RosbagRealSenseSource(PLANE_BAG, alignment="rs.align")
    with pytest.raises(DepthfixError, match="unknown alignment 'bilinear'"):
        rsbag.RosbagRealSenseSource(PLANE_BAG, alignment="bilinear")
    assert rsfile.sniff(RAW_BAG)
    assert not rsfile.sniff(tmp_path)
    other = tmp_path / "x.bag"
    other.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 100)
    assert not rsfile.sniff(other)
    with pytest.raises(Exception, match="topics"):
        rsbag.open_recording(RAW_BAG, topics=("a", "b"))


def test_listing_names_every_stream_and_the_choice():
    text = rsbag.list_recording(RAW_BAG).to_text()
    assert "Depth_0 (Stereo Module)" in text and "<- depth" in text and "<- color" in text
    assert "z16" in text and "rgb8" in text and "64x48" in text
