"""``TaskStack/Reach-v0`` under its old class name (kept for imports written against it).

:class:`ReachEnv` is :class:`taskstack.envs.core.TaskStackEnv` with ``scenario="reach"``;
the module docstring of :mod:`taskstack.envs.core` documents spaces, rewards and rates.
"""

from __future__ import annotations

from .core import TaskStackEnv


class ReachEnv(TaskStackEnv):
    """:class:`~taskstack.envs.core.TaskStackEnv` on the ``reach`` scenario (same keyword arguments, no ``scenario``)."""

    def __init__(self, **kwargs):
        super().__init__(scenario="reach", **kwargs)
