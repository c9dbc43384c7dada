"""Lift expert: the proficient operator's jittered hover point and its correction on the way down."""

from __future__ import annotations

import numpy as np

from conversion.demos.experts import operators_for
from conversion.demos.experts.lift import LiftExpert
from conversion.demos.generate_demos import observe
from lerobot_graphdiff.sim.make import OSC_POSE, make_task_env


def test_hover_point_jitters_within_its_disk_and_the_descent_targets_the_cube():
    operator = operators_for("Lift", "ph")[0]
    assert operator.hover_jitter > 0
    env = make_task_env("Lift", controller=OSC_POSE)
    try:
        env.reset()
        obs = observe(env)
        cube = np.asarray(obs["cube_pos"])
        offsets = []
        for seed in range(6):
            np.random.seed(seed)
            hover, descend = LiftExpert(env, operator).plan(obs)[:2]
            offsets.append(hover.targets(obs)[0].pos - cube)
            np.testing.assert_allclose(descend.targets(obs)[0].pos, cube + [0, 0, operator.grasp_height])
        offsets = np.array(offsets)
        horizontal = np.linalg.norm(offsets[:, :2] - operator.approach_offset, axis=1)
        assert np.all(horizontal <= operator.hover_jitter + 1e-9)
        assert horizontal.std() > 1e-3, "every episode hovers at the same point"
        np.testing.assert_allclose(offsets[:, 2], operator.hover_height + operator.grasp_height)
        np.random.seed(0)
        again = LiftExpert(env, operator).plan(obs)[0].targets(obs)[0].pos - cube
        np.testing.assert_allclose(again, offsets[0])  # reproducible from the generator's per-attempt seed
    finally:
        env.close()
