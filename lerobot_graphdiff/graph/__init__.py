"""Task scene graphs: the static spec (:mod:`.spec`) and reading it off a live robosuite sim (:mod:`.scene`)."""

from lerobot_graphdiff.graph.spec import (
    NODE_FEATURE_DIM,
    TASKS,
    EdgeType,
    NodeType,
    TaskGraphSpec,
    get_task_spec,
)

__all__ = ["NODE_FEATURE_DIM", "TASKS", "EdgeType", "NodeType", "TaskGraphSpec", "get_task_spec"]
