"""The reproduced paper as one HTML page (``magflex report --out DIR``).

* :mod:`~magflex.report.catalogue` -- the figures, animations and designs the page expects;
* :mod:`~magflex.report.collect` -- what the figure runs wrote in a run folder, what is missing;
* :mod:`~magflex.report.tables` -- validation checks computed from the runs' CSV/JSON;
* :mod:`~magflex.report.markdown` -- the README's validation and decisions sections as HTML;
* :mod:`~magflex.report.page` -- the HTML (string templates, escaped text, a media check);
* :mod:`~magflex.report.build` -- :func:`build_report`: runs what is missing, copies, writes.
"""
from .build import build_report

__all__ = ["build_report"]
