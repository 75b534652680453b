"""depthfix.campaign: camera-selection campaigns.

- :func:`discover` the captures under a root and their groups (camera, fixture, sample);
- :func:`evaluate_batch` them in parallel, resumably, locally or on Dask;
- :func:`compare` the results: fixtures x metrics x groups, median over samples, best marked;
- :func:`write_report` a self-contained HTML report of one result or a whole campaign;
- :func:`run_demo`: generate, simulate, evaluate, compare and report, end to end.

Every name loads on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from depthfix.lazy import lazy_exports

if TYPE_CHECKING:
    from depthfix.campaign.batch import BatchOptions, BatchSummary, evaluate_batch
    from depthfix.campaign.compare import CompareOptions, Comparison, compare
    from depthfix.campaign.demo import DemoOptions, run_demo
    from depthfix.campaign.discover import Campaign, CaptureRef, discover
    from depthfix.campaign.report import ReportOptions, write_report
    from depthfix.campaign.results import Record, load_records

__all__ = [
    "BatchOptions",
    "BatchSummary",
    "Campaign",
    "CaptureRef",
    "CompareOptions",
    "Comparison",
    "DemoOptions",
    "Record",
    "ReportOptions",
    "compare",
    "discover",
    "evaluate_batch",
    "load_records",
    "run_demo",
    "write_report",
]

__getattr__, __dir__ = lazy_exports(__name__, {
    "BatchOptions": "depthfix.campaign.batch",
    "BatchSummary": "depthfix.campaign.batch",
    "evaluate_batch": "depthfix.campaign.batch",
    "ReportOptions": "depthfix.campaign.report",
    "write_report": "depthfix.campaign.report",
    "DemoOptions": "depthfix.campaign.demo",
    "run_demo": "depthfix.campaign.demo",
    "CompareOptions": "depthfix.campaign.compare",
    "Comparison": "depthfix.campaign.compare",
    "compare": "depthfix.campaign.compare",
    "Campaign": "depthfix.campaign.discover",
    "CaptureRef": "depthfix.campaign.discover",
    "discover": "depthfix.campaign.discover",
    "Record": "depthfix.campaign.results",
    "load_records": "depthfix.campaign.results",
})
