"""How far an episode got: each task's milestones, in the order its demonstrations reach them.

A success rate says nothing about where the failures happen. A milestone is a named check on a robosuite env's
current state (an object grasped, lifted, in a bin); :class:`EpisodeProgress` records the first step at which each
one held, so an evaluation can report, per milestone, the share of its episodes that got there (``graphdiff-main``
prints them from the env's log, see :data:`PROGRESS_LINE`). Milestones need not be reached in order (a policy may
bin the trash before it lifts the lid), and a grasp counts once it held at any step.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

LIFTED_M = 0.05  # how far above its place at the episode's start an object counts as lifted

# What RobosuiteGraphEnv logs once per episode when it ends: "<task>: episode milestones: name=step name=- ...".
PROGRESS_LINE = re.compile(r": episode milestones: (.*)$")


@dataclass(frozen=True)
class Milestone:
    """A named check of ``reached(env, start)``: ``env`` is the robosuite env, ``start`` the z (m) at the episode's
    first step of every object a milestone of the task ``watches`` (see :data:`OBJECT_POSITIONS`)."""

    name: str
    reached: Callable[[object, dict[str, float]], bool]
    watches: str | None = None


# World position of each object whose height a milestone compares with its start.
OBJECT_POSITIONS: dict[str, Callable[[object], np.ndarray]] = {
    "cube": lambda env: env.sim.data.body_xpos[env.cube_body_id],
    "nut": lambda env: env.sim.data.body_xpos[env.obj_body_id[env.nuts[env.nut_id].name]],
    "lid": lambda env: env.transport.lid_handle_pos,
    "hammer": lambda env: env.transport.payload_pos,
}


def _height(env, name: str) -> float:
    return float(OBJECT_POSITIONS[name](env)[2])


def _grasped(obj: Callable[[object], object], robots: Sequence[int] | None = None) -> Callable:
    """Held between the fingers of one of ``robots`` (default any), by robosuite's own grasp check."""

    def check(env, start) -> bool:
        chosen = range(len(env.robots)) if robots is None else robots
        return any(env._check_grasp(gripper=env.robots[r].gripper, object_geoms=obj(env)) for r in chosen)

    return check


def _lifted(name: str) -> Milestone:
    def check(env, start) -> bool:
        return _height(env, name) >= start[name] + LIFTED_M

    return Milestone(f"{name}_lifted", check, watches=name)


def _succeeded(env, start) -> bool:
    return bool(env._check_success())


TASK_MILESTONES: dict[str, tuple[Milestone, ...]] = {
    "Lift": (
        Milestone("cube_grasped", _grasped(lambda env: env.cube)),
        Milestone("success", _succeeded),
    ),
    "NutAssemblySquare": (
        Milestone("nut_grasped", _grasped(lambda env: env.nuts[env.nut_id])),
        _lifted("nut"),
        Milestone("success", _succeeded),
    ),
    "TwoArmTransport": (
        _lifted("lid"),
        Milestone("trash_binned", lambda env, start: bool(env.transport.trash_in_trash_bin)),
        _lifted("hammer"),
        Milestone("hammer_taken_over", _grasped(lambda env: env.transport.payload, robots=(1,))),
        Milestone("hammer_binned", lambda env, start: bool(env.transport.payload_in_target_bin)),
        Milestone("success", _succeeded),
    ),
}


def task_milestones(task: str) -> tuple[Milestone, ...]:
    if task not in TASK_MILESTONES:
        raise ValueError(f"no milestones for task {task!r}: known tasks are {sorted(TASK_MILESTONES)}")
    return TASK_MILESTONES[task]


class EpisodeProgress:
    """The first step at which each of ``task``'s milestones held in one episode (None: not reached yet).

    Call :meth:`update` after every step with the robosuite env; ``start`` is read from the env at construction,
    i.e. at the episode's first state.
    """

    def __init__(self, task: str, env):
        self.milestones = task_milestones(task)
        self.start = {m.watches: _height(env, m.watches) for m in self.milestones if m.watches is not None}
        self.reached_at: dict[str, int | None] = {m.name: None for m in self.milestones}

    def update(self, step: int, env) -> None:
        for milestone in self.milestones:
            if self.reached_at[milestone.name] is None and milestone.reached(env, self.start):
                self.reached_at[milestone.name] = step

    def log_text(self) -> str:
        """``name=step`` per milestone (``name=-`` if not reached), the payload of :data:`PROGRESS_LINE`."""
        return format_milestones(self.reached_at)


def format_milestones(reached: dict[str, int | None]) -> str:
    """``name=step`` per milestone of ``reached`` (name -> first step or None), ``name=-`` if not reached."""
    return " ".join(f"{name}={'-' if step is None else step}" for name, step in reached.items())


def parse_progress_line(line: str) -> dict[str, int | None] | None:
    """The milestones of one :data:`PROGRESS_LINE` (name -> first step or None), or None if ``line`` is not one."""
    match = PROGRESS_LINE.search(line)
    if match is None:
        return None
    reached = {}
    for item in match.group(1).split():
        name, _, step = item.partition("=")
        reached[name] = None if step == "-" else int(step)
    return reached


def logged_episodes(lines: Iterable[str]) -> list[dict[str, int | None]]:
    """The milestones of every episode logged among ``lines`` (its :data:`PROGRESS_LINE`), in log order."""
    return [reached for line in lines if (reached := parse_progress_line(line)) is not None]


def milestone_rates(episodes: Sequence[dict[str, int | None]]) -> dict[str, float]:
    """Per milestone, the fraction of ``episodes`` (:func:`logged_episodes`) that reached it, in the milestones'
    order; empty for no episodes."""
    if not episodes:
        return {}
    return {name: sum(ep.get(name) is not None for ep in episodes) / len(episodes) for name in episodes[0]}
