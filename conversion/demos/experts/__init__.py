"""Scripted experts (waypoint P-controllers on OSC_POSE deltas) per task, and their operator styles.

Each task module defines ``EXPERT`` (a :class:`WaypointExpert` subclass), ``PROFICIENT`` (the ``ph``
operator) and ``OPERATORS`` (the distinct ``mh`` operators, ``PROFICIENT`` among them).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from conversion.demos.experts.base import ArmTarget, Operator, Parallel, Waypoint, WaypointExpert

STYLES = ("ph", "mh")
_TASK_MODULES = {"Lift": "lift", "NutAssemblySquare": "square", "TwoArmTransport": "transport"}


def expert_module(task: str) -> ModuleType:
    if task not in _TASK_MODULES:
        raise ValueError(f"No scripted expert for task {task!r}: expected one of {', '.join(_TASK_MODULES)}")
    return importlib.import_module(f"{__name__}.{_TASK_MODULES[task]}")


def expert_class(task: str) -> type[WaypointExpert]:
    """The expert class of a robosuite task name."""
    return expert_module(task).EXPERT


def operators_for(task: str, style: str) -> tuple[Operator, ...]:
    """The operators of a style: ``ph`` -> the task's proficient operator, ``mh`` -> all its operators."""
    if style not in STYLES:
        raise ValueError(f"Unknown style {style!r}: expected one of {', '.join(STYLES)}")
    module = expert_module(task)
    return (module.PROFICIENT,) if style == "ph" else tuple(module.OPERATORS)


__all__ = ["STYLES", "ArmTarget", "Operator", "Parallel", "Waypoint", "WaypointExpert", "expert_class", "operators_for"]
