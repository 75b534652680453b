"""depthfix.live: evaluate a camera or a recording frame by frame, at the camera's rate.

- :func:`run_live` runs the loop over an opened source and yields one
  :class:`LiveFrame` a frame (evaluated, or refused with the reason);
- :class:`FrameFeed` reads the source in a thread of its own, paced or not;
- sinks see every frame: :class:`TerminalView`, :class:`OutSink`
  (``live.jsonl``, ``summary.json``), :class:`RecordSink` (a sequence
  capture) and :class:`RerunSink` (a Rerun stream or ``.rrd`` file);
- :func:`open_source` opens ``realsense[:SERIAL]`` or any recording.
"""

from __future__ import annotations

from depthfix.lazy import attach_package

__getattr__, __dir__, __all__ = attach_package(__name__, __file__, "depthfix.live")
