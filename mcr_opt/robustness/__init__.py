"""Robustness report: a design replayed on rigs that are not the model.

``evaluate`` runs the scenario and Monte-Carlo replays (in a process pool), ``report``
formats the table and the short form ``solve`` prints (:func:`report.short_report`),
``figure`` draws ``robustness.png``, ``command`` is ``mcr-opt robustness``.
"""
