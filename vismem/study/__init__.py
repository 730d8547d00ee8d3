"""Experiment A as a study over batches of tasks (issue 11): every method and variant on the
paper task and two batches, compared task by task.

- :mod:`~vismem.study.stats`: paired ratios and the bootstrap interval of their median.
- :mod:`~vismem.study.analysis`: aggregates per batch and profile, threshold sweeps, the
  variants' verdicts, from the rows of the runs.
- :mod:`~vismem.study.rows`: those rows as a CSV (written by ``make compare``, read back by
  ``vismem report --study``).

The runs themselves are made by ``benchmarks/compare_methods.py`` (``make compare``); the
figures are drawn by :mod:`vismem.report.figures.study`.
"""
