"""auvsym.reports: theoretical bounds against simulation, as a report people read.

`build_report` writes ``index.html`` (self-contained), the PNG figures and
``report.json`` from results the CLI computes with ``verify`` and
``simulate``; `sigma_sweep` and `delta_sweep` run short simulations in
parallel processes.
"""

from .report import MARKER, PAPER_CLAIMS, build_report, check_out_dir, prepare_out_dir
from .sweeps import convergence_time, delta_sweep, sigma_sweep

__all__ = ["MARKER", "PAPER_CLAIMS", "build_report", "check_out_dir", "prepare_out_dir", "convergence_time",
           "delta_sweep", "sigma_sweep"]
