"""auvsym.reports: theoretical bounds against simulation, as a report people read.

`build_report` writes ``index.html`` (self-contained), the PNG figures and
``report.json`` from results the application layer computes (``verify``,
``simulate``, and the sigma and delta sweeps of `auvsym.sweep`).
"""

from .report import MARKER, PAPER_CLAIMS, build_report, check_out_dir, prepare_out_dir

__all__ = ["MARKER", "PAPER_CLAIMS", "build_report", "check_out_dir", "prepare_out_dir"]
