"""Sweeps: many runs of one base scenario on Ray, on one machine or a cluster.

:mod:`~iiwa_coop.sweep.spec` reads a sweep file and expands it into runs (each a list of
``--set`` overrides of the base scenario), checking every key path against the scenario
schema before anything runs; :mod:`~iiwa_coop.sweep.execute` runs them as Ray tasks, in
batches (:mod:`~iiwa_coop.sweep.batches`), into a sweep folder (``results.jsonl``, one line
per finished run); :mod:`~iiwa_coop.sweep.report` turns that folder into figures and
``report.md``.
"""
