"""Reproductions of results of the thesis, as functions that return their runs and metrics.

R.J.M. van der Struijk, *Reach Tasks in QP Robot Control* (TU/e, 2019):

* :mod:`taskstack.reproductions.reference_reach` — the reference pose reach of
  section 4.2.2 (UR5, three task points), compared with the SE(3) task (3.1);
* :mod:`taskstack.reproductions.priorities` — two conflicting point tasks under a
  strict hierarchy (1.9) and soft weighting (1.10) (Fig. 1.4), and the
  position-then-pose phase switch of section 3.4.1.

Each module runs kinematic simulations (:func:`~taskstack.simulation.simulate`,
no simulator) and summarizes them with :mod:`taskstack.analysis`; figures and
files are the business of ``scripts/reproduce_thesis.py`` and
``scripts/demo_priorities.py``. Nothing here imports matplotlib.
"""

from . import priorities, reference_reach

__all__ = ["priorities", "reference_reach"]
