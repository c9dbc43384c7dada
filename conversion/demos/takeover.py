"""Takeover demos (DAgger with a scripted expert): a trained policy drives an episode, the expert takes over
mid-way, and the expert's way from that state to success is recorded (``graphdiff-demos --takeover CKPT``).

The expert's own demos show only the states the expert visits. A policy's errors take it elsewhere (on Transport:
robot0 holding the hammer short of the handover point, robot1 away from its ready pose), where it then has nothing
to imitate. A takeover demo starts in such a state, with the expert's actions as labels.

Attempt ``k``: the checkpoint runs in the JOINT_VELOCITY env exactly as lerobot-eval runs it
(:class:`~lerobot_graphdiff.evaluation.trace.ClosedLoop`, randomised objects), from a seed of its own (at or above
:data:`FIRST_EPISODE_SEED`, so never one of an evaluation's at the jobs' default seeds, 1000 + i), for a number of steps drawn in ``window``. The
sim (model, state, the grippers' integrated commands) then moves into the expert's OSC_POSE env, the expert plans on
the episode's first state and resumes on the current one (:meth:`WaypointExpert.resume`), and the attempt is kept if
the expert succeeds within what is left of the evaluation's episode. A kept demo starts at the takeover state, like a
pushed demo: ``ep_meta["taken_over_at"]`` is the policy's step, ``ep_meta["gripper_commands"]`` the grippers'
commands there.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from conversion.demos.experts import expert_class, operators_for
from conversion.demos.experts.base import CannotResume
from conversion.demos.generate_demos import (
    Dropped,
    GenerationReport,
    attempt_seed,
    observe,
    record_expert,
    write_attempts,
)
from conversion.demos.robomimic_writer import DemoRecord, make_env_args
from conversion.robomimic_layout import EP_META_GRIPPER_COMMANDS, EP_META_TAKEN_OVER_AT
from lerobot_graphdiff.sim.grippers import gripper_commands, set_gripper_commands
from lerobot_graphdiff.sim.make import OSC_POSE, base_env_kwargs, make_task_env

FIRST_EPISODE_SEED = 10**6  # the policy's episodes are seeded at or above this: the jobs evaluate seeds 1000 + i
DEFAULT_WINDOW = (150, 450)  # Transport: from the hammer's grasp to the handover in a policy's episodes
# A takeover succeeds far less often than an expert demo (the policy's states are harder to finish from): 60 of 178
# attempts (34 %) of the first Transport checkpoint, 60 of 193 (31 %) of the second, past the old 3 per demo + 10.
TAKEOVER_ATTEMPTS_PER_DEMO = 6


class _TakeoverRunner:
    """Runs takeover attempt ``k`` (see the module docstring); one per worker process, with its policy and envs."""

    def __init__(self, task: str, checkpoint: str, seed: int, window: tuple[int, int]):
        import torch

        from lerobot_graphdiff.envs.robosuite_env import DEFAULT_EPISODE_LENGTHS
        from lerobot_graphdiff.evaluation.trace import ClosedLoop

        torch.set_num_threads(1)  # one process per core
        self.loop = ClosedLoop(checkpoint, task)
        self.env = make_task_env(task, controller=OSC_POSE)
        self.operator = operators_for(task, "ph")[0]
        self.expert_cls = expert_class(task)
        self.seed, self.window = seed, window
        self.episode_length = DEFAULT_EPISODE_LENGTHS[task]

    def __call__(self, attempt: int) -> DemoRecord | None:
        rng = np.random.default_rng([self.seed, attempt, 2])
        takeover_at = int(rng.integers(self.window[0], self.window[1] + 1))
        episode_seed = FIRST_EPISODE_SEED + attempt_seed(self.seed, attempt) % 2**30
        observation = self.loop.reset(episode_seed)
        sim = self.loop.robosuite_env.sim
        model_xml, first_state = sim.model.get_xml(), sim.get_state().flatten()
        for _ in range(takeover_at):
            observation, done = self.loop.step(self.loop.act(observation))
            if done:  # succeeded or went unstable before the takeover: nothing to recover from
                return Dropped("policy episodes ended before the takeover step")
        state, grippers = sim.get_state().flatten(), gripper_commands(self.loop.robosuite_env)

        env = self.env
        env.reset_from_xml_string(env.edit_model_xml(model_xml))
        expert = self.expert_cls(env, self.operator)
        np.random.seed(attempt_seed(self.seed, attempt))  # the expert's own draws (e.g. the lid's drop point)
        env.sim.set_state_from_flattened(first_state)
        expert.reset(observe(env))
        env.sim.set_state_from_flattened(state)
        set_gripper_commands(env, grippers)
        obs = observe(env)
        try:
            expert.resume(obs)
        except CannotResume as error:  # its message's first clause names the kind of state
            return Dropped(f"states the expert cannot resume from ({str(error).split(':')[0]})")
        meta = {EP_META_TAKEN_OVER_AT: takeover_at, EP_META_GRIPPER_COMMANDS: grippers, "operator": self.operator.name}
        demo = DemoRecord(model_file=env.sim.model.get_xml(), ep_meta=meta)
        # What is left of the evaluation's episode: a slower recovery would teach the policy to run out of time.
        budget = self.episode_length - takeover_at
        demo, success = record_expert(env, expert, obs, demo, rng, 0.0, budget)
        return demo if success else Dropped("expert recoveries that did not finish in the episode's remaining steps")

    def close(self) -> None:
        self.loop.close()
        self.env.close()


def generate_takeover_demos(
    task: str,
    checkpoint: str | Path,
    num_demos: int,
    output: str | Path,
    base: str | Path | None = None,
    seed: int = 0,
    window: tuple[int, int] = DEFAULT_WINDOW,
    max_attempts: int | None = None,
    progress: bool = True,
    workers: int = 1,
) -> GenerationReport:
    """Write ``num_demos`` takeover demos of ``checkpoint`` on ``task`` to ``output`` (robomimic layout), after
    every demo of ``base`` (a robomimic file of the same env, copied with its train/valid masks), so that one file
    holds the expert's demos and the takeovers. The takeovers get robomimic's 90/10 split among themselves.

    Attempt ``k`` depends on ``(seed, k)`` only, so a file is the same for any number of ``workers``. Raises
    RuntimeError, writing nothing, when fewer than ``num_demos`` of ``max_attempts`` (default
    ``TAKEOVER_ATTEMPTS_PER_DEMO * num_demos + 10``) attempts succeed.
    """
    import robosuite

    from lerobot_graphdiff.envs.robosuite_env import DEFAULT_EPISODE_LENGTHS

    if num_demos < 1:
        raise ValueError(f"num_demos must be >= 1, got {num_demos}")
    if not expert_class(task).supports_resume:
        raise ValueError(f"takeover demos need an expert that can take over mid-episode; {task}'s cannot")
    if not 0 < window[0] <= window[1] < DEFAULT_EPISODE_LENGTHS.get(task, 0):
        raise ValueError(
            f"window must be two steps 0 < first <= last < the {task} episode's {DEFAULT_EPISODE_LENGTHS.get(task)}, "
            f"got {window}"
        )
    if not Path(checkpoint).is_dir():
        raise FileNotFoundError(f"checkpoint {checkpoint} is not a directory (a pretrained_model folder)")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    max_attempts = max_attempts if max_attempts is not None else TAKEOVER_ATTEMPTS_PER_DEMO * num_demos + 10
    env_args = make_env_args(task, robosuite.__version__, base_env_kwargs(task, OSC_POSE))
    runner = functools.partial(_TakeoverRunner, task, str(checkpoint), seed, tuple(window))
    hint = f"{task}: the expert took over successfully in only {{kept}} of {{attempts}} attempts (wanted {num_demos}); "
    hint += "raise --max-attempts or move --takeover-window"
    run = write_attempts(
        runner, output, env_args, num_demos, max_attempts, workers, f"{task} takeover demos", hint, progress, base
    )
    return GenerationReport(
        task,
        "takeover",
        Path(output),
        num_demos,
        run.attempts,
        run.total_steps,
        run.seconds,
        {operators_for(task, "ph")[0].name: num_demos},
        copied=run.copied,
        dropped=run.dropped,
    )
