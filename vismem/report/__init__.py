"""The report (``vismem report``), by section; :mod:`vismem.stages.report` composes them.

- :mod:`~vismem.report.loading`: the workspace's tasks, their paths and runs, experiment B's
  partner task, the potential's parameters a run was made with.
- :mod:`~vismem.report.metrics`: how a metric is shown, ratios to the proposed method,
  experiment B's comparison, ``metrics.json`` and ``metrics.csv``.
- :mod:`~vismem.report.provenance`: what was run (artefacts, commands, versions, machine).
- :mod:`~vismem.report.figures`: the figures, assembled from a task
  (:mod:`~vismem.report.figures.build`) and drawn from plain arrays (the other modules).
- :mod:`~vismem.report.results`: the results as HTML (tables, failures, experiments A and B).
- :mod:`~vismem.report.study`: experiment A over the batches (``--study``), from the CSV
  of ``make compare`` through :mod:`vismem.study`.
- :mod:`~vismem.report.page`: the HTML page.
- :mod:`~vismem.report.publish`: the output folder, replaced as a whole and atomically.

The report reads only artefacts and never recomputes the method's results.
"""
