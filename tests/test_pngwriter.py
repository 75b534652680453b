"""PNGs encoded in a thread pool: every written file decodes (by PIL) to its source bit for bit, the bytes
are reproducible, and nothing is written after an error."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image
from ros_recordings import write_bag

from depthfix.atomic import atomic_directory
from depthfix.camera import Intrinsics
from depthfix.images import encode_png
from depthfix.pngwriter import PngWriter, encode_threads
from depthfix.sequence import CaptureInfo, Frame, SequenceWriter
from depthfix.sources import import_recording

K = Intrinsics(width=80, height=60, fx=70.0, fy=70.0, ppx=39.5, ppy=29.5, depth_scale=0.001)
N = 3 * 2 * encode_threads() + 1  # frames: several times the writer's window, so that writes overlap encoding


def _pil(path: Path) -> np.ndarray:
    """The file's pixels as PIL (libpng-independent zlib inflate, its own unfiltering) decodes them."""
    with Image.open(io.BytesIO(path.read_bytes())) as im:
        return np.array(im)


def _frames(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    colors = rng.integers(0, 256, (N, K.height, K.width, 3), dtype=np.uint8)
    depths = rng.integers(0, 65536, (N, K.height, K.width), dtype=np.uint16)
    depths[:, :5] = 0  # holes, and a smooth ramp that compresses (other filter choices than noise)
    depths[:, 10:20] = np.arange(K.width, dtype=np.uint16) * 700
    return colors, depths


def _write(folder: Path, colors: np.ndarray, depths: np.ndarray) -> Path:
    """Write a sequence through one reused pair of buffers, as a camera source hands its frames over."""
    color_buf, depth_buf = np.empty_like(colors[0]), np.empty_like(depths[0])
    with atomic_directory(folder) as tmp:
        w = SequenceWriter(tmp, K, CaptureInfo(source={"kind": "test"}))
        for c, d in zip(colors, depths, strict=True):
            color_buf[...], depth_buf[...] = c, d  # overwritten while the previous frames are still encoding
            w.add(Frame(color_buf, depth_buf, timestamp_s=0.0))
        w.close()
    return folder


def test_every_written_png_decodes_to_its_source_frame_bit_for_bit(tmp_path, rng):
    colors, depths = _frames(rng)
    seq = _write(tmp_path / "seq", colors, depths)
    for i in range(N):
        c, d = _pil(seq / "frames" / f"{i:06d}" / "color.png"), _pil(seq / "frames" / f"{i:06d}" / "depth.png")
        assert c.dtype == np.uint8 and c.shape == (K.height, K.width, 3)
        np.testing.assert_array_equal(c, colors[i])
        assert d.dtype == np.uint16
        np.testing.assert_array_equal(d, depths[i])


def test_the_same_frames_give_the_same_bytes_as_a_synchronous_encoding(tmp_path, rng):
    colors, depths = _frames(rng)
    a, b = _write(tmp_path / "a", colors, depths), _write(tmp_path / "b", colors, depths)
    for i in (0, N // 2, N - 1):
        rel = Path("frames") / f"{i:06d}"
        assert (a / rel / "color.png").read_bytes() == (b / rel / "color.png").read_bytes() == encode_png(colors[i])
        assert (a / rel / "depth.png").read_bytes() == (b / rel / "depth.png").read_bytes() == encode_png(depths[i])


def test_an_image_that_cannot_be_encoded_raises_and_nothing_after_it_is_written(tmp_path):
    w = PngWriter(window=2)
    w.submit(tmp_path / "ok.png", np.zeros((4, 4), np.uint16))
    w.flush()
    with pytest.raises((ValueError, cv2.error)):  # raised by the submit or the flush that reaches it
        w.submit(tmp_path / "bad.png", np.zeros((4, 4, 2), np.uint8))  # two channels: OpenCV refuses
        w.submit(tmp_path / "late.png", np.zeros((4, 4), np.uint16))
        w.flush()
    assert len(w) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.png"]
    np.testing.assert_array_equal(_pil(tmp_path / "ok.png"), np.zeros((4, 4), np.uint16))


def test_an_error_mid_sequence_leaves_no_folder_and_no_late_file(tmp_path, rng):
    colors, depths = _frames(rng)
    with pytest.raises(RuntimeError, match="source failed"), atomic_directory(tmp_path / "seq") as tmp:
        w = SequenceWriter(tmp, K, CaptureInfo(source={"kind": "test"}))
        for c, d in zip(colors, depths, strict=True):
            w.add(Frame(c, d))
        raise RuntimeError("source failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_an_import_from_an_aligned_mcap_saves_the_bag_s_frames_exactly(tmp_path, rng):
    colors, depths = _frames(rng)
    bag = write_bag(tmp_path / "bag", list(colors), list(depths), K, storage="mcap")
    s = import_recording(bag, tmp_path / "seq")
    assert s.frames == N
    for i in range(N):
        np.testing.assert_array_equal(_pil(tmp_path / "seq" / "frames" / f"{i:06d}" / "color.png"), colors[i])
        np.testing.assert_array_equal(_pil(tmp_path / "seq" / "frames" / f"{i:06d}" / "depth.png"), depths[i])
