"""Type stub and the single declaration of the lazily exported names (see depthfix.lazy)."""

from .feed import FrameFeed as FrameFeed
from .loop import LiveContext as LiveContext
from .loop import LiveFrame as LiveFrame
from .loop import LiveOptions as LiveOptions
from .loop import LiveRun as LiveRun
from .loop import Sink as Sink
from .loop import run_live as run_live
from .opening import open_source as open_source
from .records import OutSink as OutSink
from .records import RecordSink as RecordSink
from .rerunview import RerunSink as RerunSink
from .summary import LiveSummary as LiveSummary
from .terminal import TerminalView as TerminalView
from .view import view_result as view_result
from .window import TemporalWindow as TemporalWindow
