"""Scripted-expert demonstrations written in robomimic's v1.5 low-dim hdf5 layout (``graphdiff-demos``).

Each attempt resets the env with its own seed, lets a scripted operator drive it with OSC_POSE delta actions
and keeps the demo only if ``env._check_success()`` holds at its end. ``--style ph`` uses one proficient
operator, ``--style mh`` cycles through several distinct ones (recorded as ``ep_meta["operator"]``). Attempts can run
in several processes (``--workers``) without changing the file.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from conversion.demos.experts import expert_class, operators_for
from conversion.demos.experts.base import GRIPPER_OPEN, Push
from conversion.demos.robomimic_writer import DemoRecord, RobomimicWriter, make_env_args, robomimic_obs
from conversion.parallel import ordered_map
from conversion.robomimic_layout import EP_META_GRIPPER_COMMANDS, EP_META_PUSHED_AT
from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.sim.grippers import gripper_commands
from lerobot_graphdiff.sim.make import OSC_POSE, base_env_kwargs, make_task_env

# A demo ends once success has held this many consecutive steps, so its last recorded state is a success.
SUCCESS_HOLD_STEPS = 2


@dataclass
class GenerationReport:
    """What a :func:`generate_demos` run produced and how well the expert did."""

    task: str
    style: str
    output: Path
    num_demos: int
    attempts: int
    total_steps: int
    seconds: float
    operators: dict[str, int] = field(default_factory=dict)
    pushed: int = 0  # demos recorded from a push on (Operator.push_rate)
    copied: int = 0  # demos copied from another file before these (takeover demos' base)
    dropped: dict[str, int] = field(default_factory=dict)  # attempts not kept, by Dropped.reason

    @property
    def success_rate(self) -> float:
        return self.num_demos / self.attempts if self.attempts else 0.0

    @property
    def demos_per_second(self) -> float:
        return self.num_demos / self.seconds if self.seconds > 0 else float("inf")

    def summary(self) -> str:
        operators = ", ".join(f"{name} {count}" for name, count in self.operators.items())
        pushed = f"\npushed: {self.pushed} demos start where a push left the arm" if self.pushed else ""
        copied = f"\ncopied first: {self.copied} demos of the base file" if self.copied else ""
        dropped = ", ".join(f"{count} {reason}" for reason, count in sorted(self.dropped.items(), key=lambda x: -x[1]))
        dropped = f"\nnot kept: {dropped}" if dropped else ""
        return (
            f"{self.num_demos} {self.task} demos ({self.style}, {self.total_steps} steps) -> {self.output}\n"
            f"{'takeovers kept' if self.style == 'takeover' else 'expert success rate'}: "
            f"{self.num_demos}/{self.attempts} = {100 * self.success_rate:.1f}%\n"
            f"speed: {self.demos_per_second:.2f} demos/s ({self.seconds:.1f} s)\n"
            f"operators: {operators}{pushed}{copied}{dropped}"
        )


def attempt_seed(seed: int, attempt: int) -> int:
    """The seed of attempt ``attempt`` of a generation seeded ``seed`` (robosuite's placements come from np.random)."""
    return int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])


def observe(env) -> dict:
    """The env's observation of its current sim state, as robomimic extracts it (set state, ``forward``).

    ``env.step`` computes observations from kinematics one substep old, so recompute after ``forward``.
    robosuite's object-to-eef observables read the object pose cached by the previous update (zeros right
    after ``reset``): updating twice makes every value that of the current state.
    """
    env.sim.forward()
    env._get_observations(force_update=True)
    return env._get_observations(force_update=True)


def episode_budget(task: str) -> int:
    """Steps an attempt may take: the expert's own budget, at most the evaluation episode's length (a demo that
    only succeeds later teaches a policy to run out of time)."""
    from lerobot_graphdiff.envs.robosuite_env import DEFAULT_EPISODE_LENGTHS  # lazy, as in takeover.py

    return min(expert_class(task).max_steps, DEFAULT_EPISODE_LENGTHS[task])


def run_episode(env, expert, num_robots: int, rng: np.random.Generator, noise: float, max_steps: int):
    """Reset the env (placements come from np.random) and roll one episode out; returns (DemoRecord, success).

    With a :class:`~conversion.demos.experts.base.Push` drawn for the episode (``Operator.push_rate``), the
    steps up to its end are not recorded: the demo starts at the pushed state (``ep_meta["pushed_at"]`` its step,
    ``ep_meta["gripper_commands"]`` the grippers' integrated commands there).
    """
    env.reset()
    obs = observe(env)
    demo = DemoRecord(model_file=env.sim.model.get_xml())
    demo.ep_meta = dict(env.get_ep_meta()) if hasattr(env, "get_ep_meta") else {}
    expert.reset(obs)
    push = Push.draw(expert.operator, num_robots, rng)
    return record_expert(env, expert, obs, demo, rng, noise, max_steps, push)


def record_expert(
    env, expert, obs: dict, demo: DemoRecord, rng: np.random.Generator, noise: float, max_steps: int, push=None
) -> tuple[DemoRecord, bool]:
    """Let ``expert`` (planned for the env's current state ``obs``) drive for up to ``max_steps`` steps, appending
    each step to ``demo``; returns (demo, success). ``noise`` and ``push`` as in :func:`run_episode`."""
    num_robots = len(env.robots)
    gripper = np.full(num_robots, GRIPPER_OPEN)
    current = robomimic_obs(obs, num_robots)
    successes_in_a_row = 0
    for step in range(max_steps):
        state = env.sim.get_state().flatten()
        pushed = push is not None and push.covers(step)
        if pushed:
            action = push.action(gripper)
        else:
            action = expert.policy(obs)
            if noise > 0:
                arm_dims = np.ones(action.shape, dtype=bool)
                arm_dims[6::7] = False  # every 7th entry is a gripper command
                action = np.where(arm_dims, action + rng.normal(0.0, noise, action.shape), action)
        action = np.clip(action, -1.0, 1.0)
        gripper = action[6::7].copy()
        _, reward, _, _ = env.step(action)
        obs = observe(env)
        following = robomimic_obs(obs, num_robots)
        if pushed:
            current = following
            if not push.covers(step + 1):  # the recording starts from the state the push left
                meta = {EP_META_PUSHED_AT: push.start, EP_META_GRIPPER_COMMANDS: gripper_commands(env)}
                demo = DemoRecord(model_file=demo.model_file, ep_meta={**demo.ep_meta, **meta})
                successes_in_a_row = 0
            continue
        demo.add_step(state, current, action, reward, following)
        current = following
        successes_in_a_row = successes_in_a_row + 1 if env._check_success() else 0
        if successes_in_a_row >= SUCCESS_HOLD_STEPS:
            return demo, True
    return demo, False


class _AttemptRunner:
    """Runs attempt ``k`` of a generation: reset with the seed of ``(seed, k)``, roll out operator ``k mod n``.

    The outcome of an attempt depends on nothing but ``k``, so attempts can run in any process and order and a
    file is the same whatever the number of workers. One runner (with its env) lives in each worker process.
    """

    def __init__(self, task: str, style: str, seed: int, noise: float, push_rate: float | None = None):
        self.env = make_task_env(task, controller=OSC_POSE)
        self.operators = operators_for(task, style)
        if push_rate is not None:
            self.operators = tuple(dataclasses.replace(op, push_rate=push_rate) for op in self.operators)
        self.expert_cls = expert_class(task)
        self.max_steps = episode_budget(task)
        self.num_robots = get_task_spec(task).num_robots
        self.seed, self.noise = seed, noise

    def __call__(self, attempt: int) -> DemoRecord | None:
        """The demo of ``attempt`` if the expert succeeded, else None."""
        operator = self.operators[attempt % len(self.operators)]
        np.random.seed(attempt_seed(self.seed, attempt))  # robosuite samples placements from np.random
        rng = np.random.default_rng([self.seed, attempt, 1])
        expert = self.expert_cls(self.env, operator)
        demo, success = run_episode(self.env, expert, self.num_robots, rng, self.noise, self.max_steps)
        if not success:
            return None
        demo.ep_meta["operator"] = operator.name
        return demo

    def close(self) -> None:
        self.env.close()


def generate_demos(
    task: str,
    num_demos: int,
    output: str | Path,
    seed: int = 0,
    noise: float = 0.0,
    style: str = "ph",
    max_attempts: int | None = None,
    progress: bool = True,
    workers: int = 1,
    push_rate: float | None = None,
) -> GenerationReport:
    """Write ``num_demos`` successful scripted demos of ``task`` to ``output`` (robomimic v1.5 low-dim layout).

    Attempt ``k`` resets the env with a seed derived from ``(seed, k)`` and is driven by operator ``k`` modulo the
    style's operators; the demos are the first ``num_demos`` successful attempts, so a file is reproducible and
    the same for any number of ``workers`` (processes running attempts side by side). Failed attempts are
    discarded; after ``max_attempts`` (default ``3 * num_demos + 10``) a RuntimeError is raised and no file is
    written. ``push_rate`` (default: each operator's own) is the share of attempts recorded from a push on
    (:class:`~conversion.demos.experts.base.Push`).
    """
    import robosuite

    if num_demos < 1:
        raise ValueError(f"num_demos must be >= 1, got {num_demos}")
    if noise < 0:
        raise ValueError(f"noise must be >= 0, got {noise}")
    if push_rate is not None and not 0.0 <= push_rate <= 1.0:
        raise ValueError(f"push_rate must be in [0, 1], got {push_rate}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    operators_for(task, style)  # an unknown task or style fails here, before any process starts
    max_attempts = max_attempts if max_attempts is not None else 3 * num_demos + 10
    env_args = make_env_args(task, robosuite.__version__, base_env_kwargs(task, OSC_POSE))
    runner = functools.partial(_AttemptRunner, task, style, seed, noise, push_rate)
    hint = f"{task} expert ({style}) succeeded in only {{kept}} of {{attempts}} attempts (wanted {num_demos}); "
    hint += f"raise --max-attempts or lower --noise (now {noise})"
    run = write_attempts(
        runner, output, env_args, num_demos, max_attempts, workers, f"{task} demos ({style})", hint, progress
    )
    used = Counter(meta["operator"] for meta in run.ep_metas)
    pushed = sum(EP_META_PUSHED_AT in meta for meta in run.ep_metas)
    return GenerationReport(
        task, style, Path(output), num_demos, run.attempts, run.total_steps, run.seconds, dict(used), pushed
    )


@dataclass(frozen=True)
class AttemptsRun:
    """What :func:`write_attempts` wrote: attempts made, steps and ``ep_meta`` of the demos kept, demos copied,
    the attempts not kept by :class:`Dropped` reason."""

    attempts: int
    total_steps: int
    ep_metas: list[dict]
    copied: int
    seconds: float
    dropped: dict[str, int]


@dataclass(frozen=True)
class Dropped:
    """An attempt that keeps no demo, and why (a runner's answer in place of None, counted in the report)."""

    reason: str


def write_attempts(
    make_runner,
    output: str | Path,
    env_args: dict,
    num_demos: int,
    max_attempts: int,
    workers: int,
    desc: str,
    give_up: str,
    progress: bool = True,
    base: str | Path | None = None,
) -> AttemptsRun:
    """Write the demos of attempts 0, 1, ... (``make_runner()(k)``: a DemoRecord, or None or a :class:`Dropped`
    for a failure, see :func:`~conversion.parallel.ordered_map`) to ``output`` until ``num_demos`` are kept, after
    the demos of ``base`` (copied with their masks). After ``max_attempts`` raises RuntimeError(``give_up`` formatted with ``kept`` and
    ``attempts``), writing nothing."""
    attempts = total_steps = 0
    ep_metas, dropped = [], Counter()
    start = time.perf_counter()
    outcomes = ordered_map(make_runner, range(max_attempts), workers)
    try:
        with (
            RobomimicWriter(output, env_args) as writer,
            tqdm(total=num_demos, desc=desc, unit="demo", disable=not progress) as bar,
        ):
            copied = writer.copy_demos_from(base) if base is not None else 0
            while writer.num_demos < num_demos:
                if attempts >= max_attempts:
                    reasons = ", ".join(f"{count} {reason}" for reason, count in dropped.most_common())
                    reasons = f" (not kept: {reasons})" if reasons else ""
                    raise RuntimeError(give_up.format(kept=writer.num_demos, attempts=attempts) + reasons)
                demo = next(outcomes)
                attempts += 1
                if isinstance(demo, Dropped):
                    dropped[demo.reason] += 1
                elif demo is not None:
                    writer.add_demo(demo)
                    ep_metas.append(demo.ep_meta)
                    total_steps += len(demo)
                    bar.update(1)
                bar.set_postfix(success=f"{writer.num_demos}/{attempts}")
    finally:
        outcomes.close()
    return AttemptsRun(attempts, total_steps, ep_metas, copied, time.perf_counter() - start, dict(dropped))
