"""Waypoint experts: a sequence of end-effector targets tracked by a P-controller on OSC_POSE delta actions.

An OSC_POSE action per robot is (dx, dy, dz, rx, ry, rz, gripper) in [-1, 1], where +-1 commands
+-``output_max`` (robosuite default 0.05 m, 0.5 rad) in the robot's base frame and the gripper is -1 open,
+1 close. Targets are world-frame positions plus a yaw of the (downward-pointing) gripper; the expert turns
them into base-frame deltas. The gripper frame is robosuite's ``grip_site`` (fingers close along its x-axis).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import robosuite.utils.transform_utils as T

from lerobot_graphdiff.graph.rotation import rot_z

GRIPPER_OPEN = -1.0
GRIPPER_CLOSED = 1.0
# robosuite's default OSC_POSE output_max (what the stored controller config uses): m and rad per unit action.
OSC_POSITION_SCALE = 0.05
OSC_ROTATION_SCALE = 0.5
MAX_ROTATION_COMMAND = 0.5  # turning faster than 0.25 rad per step makes OSC overshoot
# Gripper pointing straight down, fingers closing along world y: grip_site x -> world y, z -> world -z.
GRIPPER_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class Operator:
    """How one (simulated) human operator drives a task: the knobs that make demos differ between operators.

    approach_offset: world (dx, dy) of the hover waypoint relative to the grasp point, i.e. the direction
        the gripper comes from before descending.
    hover_height: height of the hover waypoint above the grasp point (m).
    hover_jitter: radius (m) of a disk in which the hover point is displaced at random in every episode: the
        operator hovers roughly above the part and corrects on the way down, so the demos show the descent from
        off-centre states a policy reaches when its reach is a few centimetres off.
    place_jitter: radius (m) of a disk in which a free placement point (one the task leaves to the operator, as
        Transport's lid drop) is displaced at random in every episode, so the demos show the object set down over
        an area and the release timed by the height, not by one point a policy must hit to the centimetre.
    grasp_height: z offset of the grasp point relative to the grasped part (m).
    yaw_offset: extra gripper yaw at the grasp (rad); experts keep it a symmetry of the grasped part.
    speed: largest translation command (fraction of ``output_max``), i.e. how fast the operator moves.
    loaded_speed: ``speed`` in the phases that move a load which swings when moved fast (``Waypoint.loaded``:
        Transport's hammer); None keeps ``speed``.
    gain: P gain (1 = command the whole remaining error each step, before clipping).
    pause_steps: steps the operator waits at the hover point and after closing the gripper.
    close_steps: steps the gripper command is held closed before lifting.
    lift_height: how high the operator lifts the object (m).
    regrasp_rate: share of episodes in which the operator first closes the gripper on nothing beside the grasp
        point, opens it and grasps again (experts that support it: Square), so the demos show the way back from
        a missed grasp, which a policy otherwise never sees.
    push_rate: share of episodes recorded from a push on (see :class:`Push`): at a step drawn in
        ``push_window``, the arms are driven off the expert's path for ``push_steps`` steps by a constant random
        command (translation and yaw entries drawn with standard deviation ``push_scale``; the grippers hold
        their command); the demo starts where the push ends, so it shows the expert's way back from the
        centimetre drifts a policy makes, with the expert's own actions as labels.
    """

    name: str
    approach_offset: tuple[float, float] = (0.0, 0.0)
    hover_height: float = 0.08
    hover_jitter: float = 0.0
    place_jitter: float = 0.0
    grasp_height: float = 0.0
    yaw_offset: float = 0.0
    speed: float = 0.6
    loaded_speed: float | None = None
    gain: float = 1.0
    pause_steps: int = 0
    close_steps: int = 12
    lift_height: float = 0.15
    regrasp_rate: float = 0.0
    push_rate: float = 0.0
    push_window: tuple[int, int] = (10, 150)
    push_steps: int = 6
    push_scale: float = 0.15


# The OSC_POSE entries a push drives (per robot: dx, dy, dz, rz); rx and ry stay 0, the gripper holds its command.
PUSHED_ENTRIES = (0, 1, 2, 5)


@dataclass(frozen=True)
class Push:
    """A push of the arms off the expert's path: from step ``start`` on, ``steps`` steps of ``command`` (R, 7)
    instead of the expert's actions, the grippers holding the command they had."""

    start: int
    steps: int
    command: np.ndarray

    def covers(self, step: int) -> bool:
        return self.start <= step < self.start + self.steps

    def action(self, gripper: np.ndarray) -> np.ndarray:
        """The push's action for one step, the grippers at ``gripper`` (R,)."""
        command = self.command.copy()
        command[:, -1] = gripper
        return command.reshape(-1)

    @staticmethod
    def draw(operator: Operator, num_robots: int, rng: np.random.Generator) -> Push | None:
        """This episode's push, with probability ``operator.push_rate`` (no draw at all at rate 0, so demo files
        without pushes stay the same)."""
        if operator.push_rate <= 0 or rng.uniform() >= operator.push_rate:
            return None
        low, high = operator.push_window
        command = np.zeros((num_robots, 7))
        command[:, PUSHED_ENTRIES] = rng.normal(0.0, operator.push_scale, (num_robots, len(PUSHED_ENTRIES)))
        return Push(int(rng.integers(low, high + 1)), operator.push_steps, np.clip(command, -1.0, 1.0))


class CannotResume(ValueError):
    """A mid-episode state from which an expert's plan cannot go on (e.g. past the phase it could take over in)."""


@dataclass(frozen=True)
class ArmTarget:
    """Where one arm should go: world position of the grip site, gripper yaw (rad), gripper command."""

    pos: np.ndarray
    yaw: float
    gripper: float


@dataclass(frozen=True)
class Waypoint:
    """One phase: ``targets(obs)`` (one :class:`ArmTarget` per robot, or the track's own robot's one in a
    :class:`Parallel` block; recomputed every step, so it follows moving objects) is tracked until every arm is
    within ``tolerance`` (m) and the phase is at least ``hold_steps`` old, or until ``max_steps``.
    ``tolerance=None`` means only ``hold_steps`` ends the phase. ``speed_scale`` scales the operator's speed in
    this phase (e.g. a careful final descent);
    ``settle_steps`` is how many consecutive steps the arms must stay within ``tolerance`` (no overshoot);
    ``loaded`` marks a phase that moves a swinging load, driven at the operator's ``loaded_speed``.
    """

    name: str
    targets: Callable[[dict], list[ArmTarget]]
    tolerance: float | None = 0.01
    hold_steps: int = 0
    max_steps: int = 120
    speed_scale: float = 1.0
    settle_steps: int = 1
    loaded: bool = False


@dataclass(frozen=True)
class Parallel:
    """Phases in which the arms work independently: ``tracks[i]`` is robot i's own list of phases (Waypoints whose
    ``targets`` return one ArmTarget, that robot's), each ended by that robot's progress alone, so that one arm's
    grasp or release never waits for the other's reach. The block ends once every track has ended; an arm whose
    track has ended holds its last target meanwhile."""

    name: str
    tracks: tuple[tuple[Waypoint, ...], ...]


class _Sequence:
    """Where a list of phases (Waypoints or Parallel blocks) stands for some robots: the current phase, its age,
    and when it ends (its robots within ``tolerance`` for ``settle_steps`` steps once it is ``hold_steps`` old, or
    at ``max_steps``); once every phase has ended, the robots hold the last targets."""

    def __init__(self, phases: list[Waypoint | Parallel], robots: tuple[int, ...]):
        self.phases, self.robots = phases, robots
        self.index = self.steps = self.settled = 0
        self.held: list[tuple[ArmTarget, float]] = []
        self.tracks: list[_Sequence] = []

    @property
    def finished(self) -> bool:
        return self.index >= len(self.phases)

    @property
    def name(self) -> str:
        """The current phase's name; in a Parallel block, each track's, joined by '/'."""
        if self.finished:
            return "done"
        if self.tracks:
            return "/".join(track.name for track in self.tracks)
        phase = self.phases[self.index]
        if isinstance(phase, Parallel):  # not started yet: each track's first phase
            return "/".join(track[0].name if track else "done" for track in phase.tracks)
        return phase.name

    def step(self, expert: WaypointExpert, obs: dict) -> list[tuple[ArmTarget, float]]:
        """This step's target and speed for each of the robots; moves on when the current phase ends."""
        if self.finished:
            return self.held
        phase = self.phases[self.index]
        if isinstance(phase, Parallel):
            if not self.tracks:
                if len(phase.tracks) != len(self.robots):
                    raise ValueError(
                        f"Parallel block {phase.name!r} has {len(phase.tracks)} tracks for {len(self.robots)} robots"
                    )
                self.tracks = [_Sequence(list(track), (robot,)) for robot, track in zip(self.robots, phase.tracks)]
            commands = [command for track in self.tracks for command in track.step(expert, obs)]
            ended = all(track.finished for track in self.tracks)
        else:
            speed = phase.speed_scale * expert.phase_speed(phase)
            commands = [(target, speed) for target in phase.targets(obs)]
            if len(commands) != len(self.robots):
                raise ValueError(f"phase {phase.name!r} gave {len(commands)} targets for robots {self.robots}")
            self.steps += 1
            reached = phase.tolerance is None or all(
                np.linalg.norm(target.pos - expert.eef_pos(robot)) < phase.tolerance
                for robot, (target, _) in zip(self.robots, commands)
            )
            self.settled = self.settled + 1 if reached else 0
            settled = self.settled >= phase.settle_steps
            ended = (settled and self.steps >= phase.hold_steps) or self.steps >= phase.max_steps
        self.held = [(ArmTarget(t.pos.copy(), t.yaw, t.gripper), expert.operator.speed) for t, _ in commands]
        if ended:
            self.index += 1
            self.steps = self.settled = 0
            self.tracks = []
        return commands


def _disk_offset(radius: float) -> np.ndarray:
    """A horizontal offset (3,) drawn uniformly within a disk of ``radius`` (m), from ``np.random``."""
    angle, r = np.random.uniform(0.0, 2 * np.pi), radius * np.sqrt(np.random.uniform())
    return r * np.array([np.cos(angle), np.sin(angle), 0.0])


def yaw_of(rotation: np.ndarray) -> float:
    """Yaw of a gripper frame: angle of its finger axis (x) in the world xy-plane, 0 = world y."""
    finger_axis = rotation[:, 0]
    return float(np.arctan2(-finger_axis[0], finger_axis[1]))


class WaypointExpert(ABC):
    """A scripted expert: ``reset(obs)`` after ``env.reset()``, then ``policy(obs) -> action`` every step.

    Subclasses give the task's phases in :meth:`plan` (:class:`Waypoint` for all arms at once, :class:`Parallel`
    for arms working independently); ``finished`` is True once the last phase has ended (the arms then hold their
    last targets). ``max_steps`` is the episode budget the generator allows.
    Experts may read the sim (object and site poses) beyond ``obs``: they are privileged demonstrators.
    """

    max_steps: int = 300
    supports_resume: bool = False  # whether plan(obs, resume=True) exists (see resume)

    def __init__(self, env, operator: Operator):
        self.env = env
        self.operator = operator
        self._sequence = _Sequence([], ())

    @abstractmethod
    def plan(self, obs: dict) -> list[Waypoint | Parallel]:
        """The task's phases for the episode that ``obs`` starts."""

    def reset(self, obs: dict) -> None:
        self._sequence = _Sequence(self.plan(obs), tuple(range(len(self.env.robots))))

    def resume(self, obs: dict) -> None:
        """Take over mid-episode (from a policy's state, for takeover demos): re-plan with ``plan(obs,
        resume=True)``, which leaves out the phases whose goal the sim's state already holds. Call :meth:`reset` on
        the episode's first state before, in the same sim: an expert may keep poses of it (the arms' rest yaws).
        Raises :class:`CannotResume` for a state the plan has no phase for, NotImplementedError for an expert
        without ``supports_resume``."""
        if not self.supports_resume:
            raise NotImplementedError(f"{type(self).__name__} cannot take over mid-episode")
        self._sequence = _Sequence(self.plan(obs, resume=True), tuple(range(len(self.env.robots))))

    @property
    def finished(self) -> bool:
        return self._sequence.finished

    @property
    def phase_name(self) -> str:
        """The current phase's name ("done" at the end); in a Parallel block, each arm's, joined by '/' (before
        the block's first step, each track's first phase)."""
        return self._sequence.name

    # --- robot state ----------------------------------------------------------------------------------------
    def eef_pos(self, robot: int) -> np.ndarray:
        site = self.env.robots[robot].eef_site_id["right"]
        return np.array(self.env.sim.data.site_xpos[site])

    def eef_rotation(self, robot: int) -> np.ndarray:
        site = self.env.robots[robot].eef_site_id["right"]
        return np.array(self.env.sim.data.site_xmat[site]).reshape(3, 3)

    def eef_yaw(self, robot: int) -> float:
        return yaw_of(self.eef_rotation(robot))

    def base_rotation(self, robot: int) -> np.ndarray:
        body = self.env.sim.model.body_name2id(self.env.robots[robot].robot_model.root_body)
        return np.array(self.env.sim.data.body_xmat[body]).reshape(3, 3)

    # --- episode randomness (np.random: the generator seeds it per attempt, so a demo file is reproducible) ---
    def hover_offset(self) -> np.ndarray:
        """This episode's hover point relative to the grasp point: the operator's approach offset and height,
        displaced uniformly within the ``hover_jitter`` disk."""
        op = self.operator
        return np.array([*op.approach_offset, op.hover_height]) + _disk_offset(op.hover_jitter)

    def place_offset(self) -> np.ndarray:
        """This episode's horizontal displacement (3,) of a free placement point, uniform within the
        ``place_jitter`` disk (no draw at radius 0, so demo files made before the jitter existed stay the same)."""
        return _disk_offset(self.operator.place_jitter) if self.operator.place_jitter > 0 else np.zeros(3)

    def draws_regrasp(self) -> bool:
        """Whether this episode starts with a missed grasp (probability ``regrasp_rate``)."""
        return bool(np.random.uniform() < self.operator.regrasp_rate)

    # --- control --------------------------------------------------------------------------------------------
    def arm_action(self, robot: int, target: ArmTarget, speed: float) -> np.ndarray:
        """OSC_POSE delta action (7,) moving ``robot`` toward ``target`` (P-control, clipped to ``speed``)."""
        op = self.operator
        to_base = self.base_rotation(robot).T
        pos_error = to_base @ (target.pos - self.eef_pos(robot))
        translation = op.gain * pos_error / OSC_POSITION_SCALE
        norm = np.linalg.norm(translation)
        if norm > speed:
            translation *= speed / norm
        desired = rot_z(target.yaw) @ GRIPPER_DOWN
        rotation_error = T.quat2axisangle(T.mat2quat(desired @ self.eef_rotation(robot).T))
        rotation = np.clip(to_base @ rotation_error / OSC_ROTATION_SCALE, -MAX_ROTATION_COMMAND, MAX_ROTATION_COMMAND)
        return np.concatenate([translation, rotation, [target.gripper]])

    def policy(self, obs: dict) -> np.ndarray:
        """Action for the current step (all robots concatenated); advances the phase when its target is reached."""
        commands = self._sequence.step(self, obs)
        return np.concatenate([self.arm_action(i, target, speed) for i, (target, speed) in enumerate(commands)])

    def phase_speed(self, phase: Waypoint) -> float:
        """The operator's speed for ``phase`` (before its ``speed_scale``): ``loaded_speed`` in a loaded phase."""
        loaded_speed = self.operator.loaded_speed
        return loaded_speed if phase.loaded and loaded_speed is not None else self.operator.speed
