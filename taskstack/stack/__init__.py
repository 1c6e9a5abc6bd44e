"""The task stack: priority levels solved as a strict hierarchy (eq. 1.9) or soft-weighted (eq. 1.10).

* :mod:`taskstack.stack.levels` — :class:`Level`, :class:`LevelReport`, :class:`StackOutput`;
* :mod:`taskstack.stack.task_stack` — :class:`TaskStack`, the one engine of both modes;
* :mod:`taskstack.stack._kernels` — the compiled level step (posed, solved, certified, applied).
"""

from .levels import Level, LevelReport, StackOutput
from .task_stack import MODES, StackStatistics, TaskStack

__all__ = ["Level", "LevelReport", "MODES", "StackOutput", "StackStatistics", "TaskStack"]
