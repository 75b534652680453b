"""A sequence's compact stack: the temporal median in blocks against numpy's nanmedian, its memory, the read-ahead."""

from __future__ import annotations

import threading
import time
import tracemalloc

import numpy as np
import pytest

from depthfix.camera import Intrinsics
from depthfix.capture import Capture, depth_to_mm
from depthfix.errors import DepthfixError
from depthfix.evaluator.framestack import FrameStack, stack_bytes_per_frame
from depthfix.evaluator.metrology import temporal
from depthfix.evaluator.metrology.temporal import temporal_median, temporal_noise
from depthfix.evaluator.options import EvaluateOptions
from depthfix.limits import DEFAULT_LIMITS
from depthfix.readahead import read_ahead
from depthfix.sequence import Frame

SCALES = (1e-4, 1e-3, 1.234567e-4)  # metres per unit: the simulator's, RealSense's, and one with no short binary form
SMALL_BLOCK = 200  # values per block in the median tests: blocks of 1 to 6 rows of a 23 x 31 stack
STACK_BLOCK = 20_000  # in the memory test: 19 200 values a block (15 rows at 8 frames, 3 at 40), many blocks
# the stack is shared memory (an mmap), which tracemalloc does not see: its view of the growth from 8 to 40 frames
# is allocator rounding and the Python objects of the added frames' bookkeeping, a few kB, against 32 x 104 kB of
# stack and 32 x 166 kB for a float64 copy of the depth stack
GROWTH_SLACK_BYTES = 64_000


def _raw_stack(rng: np.random.Generator, n: int, h: int = 23, w: int = 31, holes: float = 0.3) -> np.ndarray:
    raw = rng.integers(2_000, 9_000, size=(n, h, w)).astype(np.uint16)
    raw[rng.random(raw.shape) < holes] = 0
    raw[:, 0, 0] = 0  # a pixel with no data at all
    raw[:, 0, 1] = 0
    raw[: n // 2 + 1, 0, 1] = 4321  # one with a single repeated value (and holes)
    return raw


def _oracle(raw: np.ndarray, scale_mm: float, min_frames: int) -> np.ndarray:
    """numpy's nanmedian over the float64 depths in mm, as depthfix.capture.depth_to_mm makes them."""
    mm = np.stack([depth_to_mm(f, scale_mm / 1000.0) for f in raw])
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):  # the all-NaN pixel
        out = np.nanmedian(mm, axis=0)
    out[np.count_nonzero(np.isfinite(mm), axis=0) < min_frames] = np.nan
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 4, 9, 10])
@pytest.mark.parametrize("depth_scale", SCALES)
def test_the_median_in_blocks_is_nanmedian_bit_for_bit(n, depth_scale, rng, monkeypatch):
    monkeypatch.setattr(temporal, "BLOCK_VALUES", SMALL_BLOCK)
    raw = _raw_stack(rng, n)
    scale_mm = depth_scale * 1000.0
    counts = np.count_nonzero(raw, axis=0)
    assert ((counts % 2 == 0).any() and (counts % 2 == 1).any()) or n == 1  # odd and even counts both occur
    for min_frames in (1, max(1, n // 2)):
        want = _oracle(raw, scale_mm, min_frames)
        got_raw = temporal_median(raw, min_frames, scale_mm=scale_mm)
        got_mm = temporal_median(np.stack([depth_to_mm(f, depth_scale) for f in raw]), min_frames)
        # bit for bit: the same float64 values, NaN where the oracle has none
        assert np.array_equal(got_raw, want, equal_nan=True)
        assert np.array_equal(got_mm, want, equal_nan=True)


def test_an_even_count_takes_the_mean_of_the_scaled_middle_two():
    # raw 2 and 5 at 0.1 mm: (0.2 + 0.5) / 2 = 0.35, where the raw median 3.5 x 0.1 is 0.35000000000000003
    raw = np.array([2, 5, 0], dtype=np.uint16).reshape(3, 1, 1)
    got = temporal_median(raw, scale_mm=0.1)[0, 0]
    assert got == (2 * 0.1 + 5 * 0.1) / 2 == np.nanmedian([2 * 0.1, 5 * 0.1, np.nan]) == 0.35
    assert got != 3.5 * 0.1


def test_temporal_noise_of_the_raw_stack_in_blocks_is_the_float_stacks(rng, monkeypatch):
    raw = _raw_stack(rng, 12, holes=0.2)
    scale_mm = 0.1
    mm = np.where(raw > 0, raw.astype(np.float64) * scale_mm, np.nan)
    mask = rng.random(raw.shape[1:]) < 0.6
    whole = temporal_noise(mm, mask)  # one block: the whole stack
    monkeypatch.setattr(temporal, "BLOCK_VALUES", SMALL_BLOCK)
    blocks = temporal_noise(raw, mask, scale_mm=scale_mm)
    # an oracle written out: ddof 1 per pixel with enough frames, over the mask
    need = whole.min_valid_frames
    sel = mask & (np.count_nonzero(raw, axis=0) >= need)
    s1 = np.array([np.std(mm[:, y, x][np.isfinite(mm[:, y, x])], ddof=1) for y, x in np.argwhere(sel)])
    np.testing.assert_allclose(blocks.noise_median_mm, np.median(s1), rtol=1e-12)
    for t in (whole, blocks):
        assert t.pixels_measured == sel.sum() and t.min_valid_frames == need
    assert blocks.noise_median_mm == whole.noise_median_mm
    assert blocks.noise_relative_pct == whole.noise_relative_pct and blocks.valid_fraction == whole.valid_fraction
    assert np.array_equal(blocks.sigma_mm, whole.sigma_mm, equal_nan=True)
    assert np.array_equal(blocks.median_mm, whole.median_mm, equal_nan=True)
    with pytest.raises(ValueError, match="raw uint16"):
        temporal_noise(mm, scale_mm=scale_mm)


def _frames(rng: np.random.Generator, n: int, shape=(150, 200)) -> tuple[list[Capture], Intrinsics]:
    h, w = shape
    intr = Intrinsics(w, h, 300.0, 300.0, w / 2, h / 2, depth_scale=1e-4)
    colour = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    caps = []
    for _ in range(n):
        raw = rng.integers(5_000, 7_000, size=(h, w)).astype(np.uint16)
        raw[rng.random((h, w)) < 0.1] = 0
        caps.append(Capture(color=colour, depth_mm=depth_to_mm(raw, intr.depth_scale), intrinsics=intr))
    return caps, intr


def _stack_peak(caps: list[Capture], rect) -> tuple[int, FrameStack]:
    """tracemalloc's peak (bytes) over stacking the frames, the median frame and the temporal statistics."""
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        stack = FrameStack(len(caps), rect, caps[0], DEFAULT_LIMITS)
        for k, cap in enumerate(caps):
            stack.add(k, cap)
        stack.median_capture(EvaluateOptions())
        temporal_noise(stack.kept_raw, None, scale_mm=stack.scale_mm)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    return peak, stack


def test_the_stack_holds_five_bytes_a_pixel_and_the_statistics_add_no_copy_of_it(rng, monkeypatch):
    monkeypatch.setattr(temporal, "BLOCK_VALUES", STACK_BLOCK)
    caps, _ = _frames(rng, 40)
    rect = (20, 10, 180, 140)  # 160 x 130 of the 200 x 150 image
    few, _ = _stack_peak(caps[:8], rect)
    many, stack40 = _stack_peak(caps, rect)
    per_frame = stack_bytes_per_frame(rect, caps[0].color)
    assert per_frame == 160 * 130 * (2 + 3)  # uint16 depth and RGB colour a pixel
    assert stack40.raw.nbytes + stack40.color.nbytes == 40 * per_frame
    growth = many - few
    print(f"tracemalloc peak {few} B at 8 frames, {many} B at 40: {growth / 32:.0f} B a frame, stack {per_frame} B")
    # a float64 copy of the depth stack (as before) would add 8 B a pixel a frame; every temporary at 40 frames
    # (the full-size median images, the blocks) is less than half of one such copy
    assert growth <= GROWTH_SLACK_BYTES
    assert many < 40 * 160 * 130 * 8 / 2
    # the kept frames are a view of the stack, in the order added
    assert np.shares_memory(stack40.kept_raw, stack40.raw) and stack40.kept == list(range(40))
    # and the median frame read from it is numpy's nanmedian of the frames' depths
    depth = np.stack([c.depth_mm for c in caps])
    u0, v0, u1, v1 = rect
    med = stack40.median_capture(EvaluateOptions()).depth_mm
    need = temporal.min_valid_frames(40)
    with np.errstate(all="ignore"):
        want = np.nanmedian(depth[:, v0:v1, u0:u1], axis=0)
    want[np.count_nonzero(np.isfinite(depth[:, v0:v1, u0:u1]), axis=0) < need] = np.nan
    assert np.array_equal(med[v0:v1, u0:u1], want, equal_nan=True)
    assert np.isnan(med[:v0]).all() and np.isnan(med[:, :u0]).all()
    assert np.array_equal(stack40.full_depth(7)[v0:v1, u0:u1], caps[7].depth_mm[v0:v1, u0:u1], equal_nan=True)
    # an image given back is written over: frame 8 where frame 7 was, NaN still outside the rectangle
    again = stack40.full_depth(8, out=stack40.full_depth(7))
    assert np.array_equal(again[v0:v1, u0:u1], caps[8].depth_mm[v0:v1, u0:u1], equal_nan=True)
    assert np.isnan(again[:v0]).all() and np.isnan(again[:, :u0]).all() and np.isnan(again[v1:]).all()


def test_frames_written_by_a_forked_process_are_read_here_packed_in_the_frames_order(rng):
    import os

    caps, _ = _frames(rng, 6)
    raws = [rng.integers(1, 9_000, c.depth_mm.shape, dtype=np.uint16) for c in caps]  # any depth, no hole
    rect = (20, 10, 180, 140)
    u0, v0, u1, v1 = rect
    stack = FrameStack(6, rect, caps[0], DEFAULT_LIMITS)
    stack.add(2, Frame(caps[2].color, raws[2]))  # out of order, and frames 1 and 3 never (failed)
    stack.add(0, Frame(caps[0].color, raws[0]))
    pid = os.fork()
    if pid == 0:  # a child writes frames 4 and 5 into the shared stack
        code = 1
        try:
            stack.add(5, Frame(caps[5].color, raws[5]))
            stack.add(4, Frame(caps[4].color, raws[4]))
            code = 0
        finally:
            os._exit(code)
    assert os.waitpid(pid, 0)[1] == 0
    for k in (5, 4, 4):  # counted here, once each
        stack.adopt(k)
    assert stack.kept == [0, 2, 4, 5]
    want = np.stack([raws[k][v0:v1, u0:u1] for k in (0, 2, 4, 5)])  # the planted frames, in order
    assert np.array_equal(stack.kept_raw, want)
    assert np.array_equal(stack.color[:4], np.stack([caps[k].color[v0:v1, u0:u1] for k in (0, 2, 4, 5)]))
    full = stack.full_depth(4)
    assert np.array_equal(full[v0:v1, u0:u1], raws[4][v0:v1, u0:u1] * stack.scale_mm)
    with pytest.raises(RuntimeError, match="before the stack is read"):
        stack.add(1, Frame(caps[1].color, raws[1]))
    with pytest.raises(IndexError, match="frame 6 of a stack of 6"):
        FrameStack(6, rect, caps[0], DEFAULT_LIMITS).adopt(6)


def test_a_depth_that_is_not_whole_depth_units_is_refused(rng):
    caps, intr = _frames(rng, 1)
    odd = Capture(color=caps[0].color, depth_mm=caps[0].depth_mm + 0.03, intrinsics=intr)
    stack = FrameStack(1, (0, 0, 200, 150), odd, DEFAULT_LIMITS)
    with pytest.raises(DepthfixError, match="not a whole number of depth units"):
        stack.add(0, odd)


def test_read_ahead_delivers_in_order_reads_in_its_thread_and_charges_an_error_to_its_item():
    main = threading.get_ident()
    started: list[int] = []
    threads: set[int] = set()

    def read(k: int) -> int:
        started.append(k)
        threads.add(threading.get_ident())
        time.sleep(0.002 * (k % 3))  # uneven decode times
        if k == 3:
            raise DepthfixError("frame 3: color.png is not a PNG")
        return k * k

    got = []
    for k, fut in enumerate(read_ahead(read, 8, ahead=2)):
        assert max(started) <= k + 2  # never more than `ahead` items beyond the one being used
        try:
            got.append(fut.result())
        except DepthfixError as exc:
            got.append(exc.message)
    assert got == [0, 1, 4, "frame 3: color.png is not a PNG", 16, 25, 36, 49]
    assert started == list(range(8)) and len(threads) == 1 and main not in threads


def test_closing_read_ahead_early_stops_reading():
    started: list[int] = []

    def read(k: int) -> int:
        started.append(k)
        time.sleep(0.01)
        return k

    it = read_ahead(read, 100, ahead=2)
    assert next(it).result() == 0
    it.close()  # what an exception in the consumer (Ctrl-C) does
    n = len(started)
    time.sleep(0.05)
    assert len(started) == n <= 4


def test_a_frame_s_raw_depth_image_is_kept_as_the_depth_converted_back_would_be(rng, tmp_path):
    # the sequence's reader hands the 16-bit image it decoded: the stack keeps it without converting the depth back
    from depthfix.captureformat import read_frame_folder, read_frame_images
    from depthfix.images import encode_png

    caps, intr = _frames(rng, 3)
    raws = []
    for k, cap in enumerate(caps):
        folder = tmp_path / f"{k}"
        folder.mkdir()
        raw = np.rint(np.nan_to_num(cap.depth_mm) / (intr.depth_scale * 1000.0)).astype(np.uint16)
        (folder / "depth.png").write_bytes(encode_png(raw))
        (folder / "color.png").write_bytes(encode_png(cap.color))
        _, raw_read, _ = read_frame_images(folder, intr)
        read = read_frame_folder(folder, intr)
        assert np.array_equal(raw_read, raw) and np.array_equal(read.depth_mm, cap.depth_mm, equal_nan=True)
        raws.append(raw_read)
    rect = (20, 10, 180, 140)
    converted, given = (FrameStack(3, rect, caps[0], DEFAULT_LIMITS) for _ in range(2))
    for k, cap in enumerate(caps):
        converted.add(k, cap)
        given.add(k, Frame(cap.color, raws[k]))
    assert np.array_equal(given.kept_raw, converted.kept_raw) and np.array_equal(given.color, converted.color)
    assert np.array_equal(given.kept_raw[2], raws[2][10:140, 20:180])
