"""The report's figures (paper Fig. 3–8 and the ones beyond the paper).

Assembly, from a task's data: :mod:`~.build` (the list in page order and the paper's figures),
:mod:`~.build_beyond` (the others) and :mod:`~.figure` (what they share). Drawing, from plain
arrays and an output path, one figure each, returning the written paths and never reading an
artefact or computing a result of the method: :mod:`~.style` (what every plot shares),
:mod:`~.paper` (Fig. 3–8), :mod:`~.series` (3D trajectories and the curves over time),
:mod:`~.animation`, and :mod:`~.study` (experiment A over the batches, from the study's
analysis).
"""
