"""The physical task (one source of truth) and the MuJoCo model generated from it."""

from graspgait.models.task import MAX_SWITCHES, Task, TaskError

__all__ = ["MAX_SWITCHES", "Task", "TaskError"]
