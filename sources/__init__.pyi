"""Type stub and the single declaration of the lazily exported names (see depthfix.lazy)."""

from .base import Listing as Listing
from .base import Source as Source
from .base import Stream as Stream
from .devices import DeviceInfo as DeviceInfo
from .devices import list_devices as list_devices
from .importer import ImportSummary as ImportSummary
from .importer import Selection as Selection
from .importer import import_recording as import_recording
from .importer import save_source as save_source
from .planes import measure_source_plane as measure_source_plane
from .registry import FORMATS as FORMATS
from .registry import SourceFormat as SourceFormat
from .registry import list_recording as list_recording
from .registry import open_recording as open_recording
