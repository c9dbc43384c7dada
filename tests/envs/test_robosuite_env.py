"""The `robosuite` env type on real robosuite sims: parity with the converter, actions, success, seeds,
unstable sims, vector envs and rendering."""

import json
import logging

import gymnasium as gym
import numpy as np
import pytest
import torch

import lerobot_graphdiff  # noqa: F401  (registers the env type)
from conversion.to_lerobot.convert import CONVERSION_INFO_FILE
from conversion.to_lerobot.replay import joint_velocity_actions
from conversion.to_lerobot.robomimic_reader import RobomimicFile
from conversion.to_lerobot.verify import verify_conversion
from lerobot_graphdiff.envs.configuration_robosuite import RobosuiteEnvConfig
from lerobot_graphdiff.envs.robosuite_env import RobosuiteGraphEnv, to_robosuite_action
from lerobot_graphdiff.graph.features import ACTION, dataset_features
from lerobot_graphdiff.graph.scene import SceneGraphReader
from lerobot_graphdiff.graph.spec import ARM_JOINTS_PER_ROBOT, get_task_spec
from lerobot_graphdiff.sim.joint_velocity import JOINT_VELOCITY_LIMIT
from lerobot_graphdiff.sim.progress import logged_episodes

SPEC = get_task_spec("Lift")


@pytest.fixture(scope="module")
def env():
    """A Lift env without a renderer (model reloads cost ~0.3 s instead of ~2.7 s)."""
    env = RobosuiteGraphEnv("Lift", render_mode=None)
    yield env
    env.close()


@pytest.fixture(scope="module")
def dataset(lift_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(lift_dataset.repo_id, root=lift_dataset.root)


@pytest.fixture(scope="module")
def episodes(lift_dataset):
    """The converted episodes: (episode_index, demo name) in dataset order."""
    info = json.loads((lift_dataset.root / CONVERSION_INFO_FILE).read_text())
    return [(ep["episode_index"], ep["demo"]) for ep in info["episodes"]]


def _batched(obs: dict) -> dict:
    return {k: v[None] for k, v in obs.items()}


def _episode_rows(dataset, episode_index: int) -> range:
    ep = dataset.meta.episodes[episode_index]
    return range(ep["dataset_from_index"], ep["dataset_to_index"])


# --- config ---------------------------------------------------------------------------------------------------
def test_config_features_are_the_dataset_columns(dataset):
    config = RobosuiteEnvConfig(task="Lift")
    assert set(config.features_map.values()) == set(dataset_features(SPEC))
    assert set(config.features_map.values()) <= set(dataset.meta.features)
    for raw, column in config.features_map.items():
        assert tuple(config.features[raw].shape) == tuple(dataset.meta.features[column]["shape"])
    assert config.fps == dataset.fps == 20


def test_config_defaults_and_validation():
    assert [RobosuiteEnvConfig(task=t).episode_length for t in ("Lift", "NutAssemblySquare", "TwoArmTransport")] == [
        400,
        400,
        700,
    ]
    assert RobosuiteEnvConfig(task="Lift", episode_length=30).gym_kwargs["episode_length"] == 30
    assert RobosuiteEnvConfig(task="TwoArmTransport").features[ACTION].shape == (16,)
    with pytest.raises(ValueError, match="PickPlaceCan"):
        RobosuiteEnvConfig(task="PickPlaceCan")
    with pytest.raises(ValueError, match="fps"):
        RobosuiteEnvConfig(task="Lift", fps=30)
    with pytest.raises(ValueError, match="episode_length"):
        RobosuiteEnvConfig(task="Lift", episode_length=0)


# --- observations ---------------------------------------------------------------------------------------------
def test_observation_equals_converter_output(env, dataset, episodes, lift_demo_file):
    """Every column of every frame of two demos, through LeRobot's own preprocess_observation."""
    from lerobot.envs.utils import preprocess_observation

    with RobomimicFile(lift_demo_file) as source:
        for episode_index, demo_name in episodes[:2]:
            demo = source.read_demo(demo_name)
            rows = _episode_rows(dataset, episode_index)
            assert len(rows) == demo.num_frames
            for t, row in enumerate(rows):
                obs, _ = env.reset_to_state(demo.states[t])
                policy_obs = preprocess_observation(_batched(obs))
                expected = dataset[row]
                columns = [k for k in dataset_features(SPEC) if k != ACTION]
                assert sorted(policy_obs) == sorted(columns)
                for column in columns:
                    torch.testing.assert_close(policy_obs[column][0], expected[column], rtol=0, atol=1e-6, msg=column)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["NutAssemblySquare", "TwoArmTransport"])
def test_observation_equals_converter_output_on_other_tasks(task, tmp_path, fast_demo_seed):
    """As above for the other tasks, on every 5th frame of one converted demo: Square's nut and peg nodes,
    Transport's two arms, its lid_handle geom node and the converter's sim reuse across the demo."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.envs.utils import preprocess_observation

    from conversion.demos.generate_demos import generate_demos
    from conversion.to_lerobot.convert import convert_robomimic_file

    demo_file = tmp_path / f"{task}.hdf5"
    generate_demos(task, 1, demo_file, seed=fast_demo_seed(task), progress=False)
    report = convert_robomimic_file(demo_file, tmp_path / "dataset", repo_id=f"local/{task.lower()}", progress=False)
    dataset = LeRobotDataset(report.repo_id, root=report.output)
    spec = get_task_spec(task)
    columns = [k for k in dataset_features(spec) if k != ACTION]
    env = RobosuiteGraphEnv(task, render_mode=None)
    try:
        with RobomimicFile(demo_file) as source:
            demo = source.read_demo(source.demo_names()[0])
        assert len(dataset) == demo.num_frames
        env.reset_to_state(demo.states[0], model_xml=demo.model_file)
        for t in range(0, demo.num_frames, 5):
            obs, _ = env.reset_to_state(demo.states[t])
            policy_obs = preprocess_observation(_batched(obs))
            expected = dataset[t]
            assert sorted(policy_obs) == sorted(columns)
            for column in columns:
                torch.testing.assert_close(policy_obs[column][0], expected[column], rtol=0, atol=1e-6, msg=column)
    finally:
        env.close()


def test_observation_space_contains_observations(env):
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros(SPEC.action_dim, dtype=np.float32))
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("task", ["NutAssemblySquare", "TwoArmTransport"])
def test_other_tasks_step_and_render(task):
    env = RobosuiteGraphEnv(task, visualization_width=32, visualization_height=32)
    try:
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs) and not info["is_success"]
        assert obs["graph.node_positions"].shape == (get_task_spec(task).num_nodes, 3)
        for _ in range(3):
            obs, _, terminated, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        assert env.observation_space.contains(obs) and not terminated and not info["sim_unstable"]
        assert env.render().shape == (32, 32, 3)
    finally:
        env.close()


# --- actions --------------------------------------------------------------------------------------------------
def test_action_mapping_round_trip(env, lift_demo_file):
    """Demo joint speeds -> converter labels -> env action -> the JV controller's goal: the same rad/s."""
    with RobomimicFile(lift_demo_file) as source:
        demo = source.read_demo("demo_0")
    q_index = SceneGraphReader(SPEC, env.sim).robot_qpos_indices[:ARM_JOINTS_PER_ROBOT]
    arm_q = demo.states[:, 1:][:, q_index]
    final_q = demo.next_obs["robot0_joint_pos"][-1]
    arm_q = np.concatenate([arm_q, final_q[None]])[:, None, :]
    labels, clipped = joint_velocity_actions(arm_q, demo.actions, source.control_freq)
    assert clipped == 0.0
    speeds = np.diff(arm_q[:, 0], axis=0) * source.control_freq
    for t in range(0, demo.num_frames, 5):
        command = to_robosuite_action(labels[t], SPEC)
        np.testing.assert_array_equal(command, labels[t])  # the mapping is the identity on the layout
        env.reset_to_state(demo.states[t])
        env.step(labels[t])
        controller = env.robosuite_env.robots[0].part_controllers["right"]  # a reset makes new controllers
        np.testing.assert_allclose(controller.goal_vel, labels[t, :7] * JOINT_VELOCITY_LIMIT, atol=1e-6)
        np.testing.assert_allclose(controller.goal_vel, speeds[t], atol=1e-5)


def test_action_mapping_rejects_wrong_shape_and_clips():
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        to_robosuite_action(np.zeros(7), SPEC)
    np.testing.assert_array_equal(to_robosuite_action(np.full(8, 3.0), SPEC), np.ones(8))


def test_step_with_a_wrong_action_shape_raises_instead_of_ending_as_unstable(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        env.step(np.zeros(7))


def test_reset_to_state_starts_fresh_controllers_and_grippers(env, lift_demo_file):
    """Restoring a state without its model file continues as from a reload, whatever the last episode left in
    the joint-velocity integrator and the gripper's integrated command."""
    with RobomimicFile(lift_demo_file) as source:
        demo = source.read_demo("demo_0")
    still = np.zeros(SPEC.action_dim)

    def qpos_after_still_steps() -> np.ndarray:
        for _ in range(5):
            env.step(still)
        return env.sim.data.qpos.copy()

    env.reset_to_state(demo.states[0], model_xml=demo.model_file)
    after_reload = qpos_after_still_steps()
    closing_and_moving = np.concatenate([np.full(SPEC.action_dim - 1, 0.5), [1.0]])
    for _ in range(10):
        env.step(closing_and_moving)
    env.reset_to_state(demo.states[0])
    np.testing.assert_allclose(qpos_after_still_steps(), after_reload, atol=1e-6)


# --- success --------------------------------------------------------------------------------------------------
def test_success_flag_on_demo_states(env, lift_demo_file):
    with RobomimicFile(lift_demo_file) as source:
        demo = source.read_demo("demo_0")
    _, info = env.reset_to_state(demo.states[0])
    assert info["is_success"] is False
    _, info = env.reset_to_state(demo.states[-1])
    assert info["is_success"] is True


def test_replaying_converted_actions_succeeds_as_verify(env, dataset, episodes, lift_dataset):
    """The dataset's actions, stepped open-loop through the env from each demo's first state, succeed as often
    as graphdiff-convert --verify says (which replays them through the converter's own sim)."""
    successes = []
    with RobomimicFile(lift_dataset.source) as source:
        for episode_index, demo_name in episodes:
            demo = source.read_demo(demo_name)
            actions = dataset.hf_dataset.select(list(_episode_rows(dataset, episode_index)))[ACTION]
            env.reset_to_state(demo.states[0], model_xml=demo.model_file)
            success = False
            for action in actions:
                _, _, terminated, truncated, info = env.step(np.asarray(action))
                assert not info["sim_unstable"]
                success = info["is_success"]
                if terminated or truncated:
                    break
            successes.append(success)
        report = verify_conversion(lift_dataset.root, source.path, progress=False)
    assert sum(successes) == report.num_success == len(episodes)


# --- unstable simulation --------------------------------------------------------------------------------------
def _inject_huge_velocity(env):
    env.sim.data.qvel[:] = 1e12


def _inject_nan_position(env):
    env.sim.data.qpos[0] = np.nan


@pytest.mark.parametrize("inject", [_inject_huge_velocity, _inject_nan_position], ids=["huge_qvel", "nan_qpos"])
def test_unstable_sim_ends_episode_as_failure(env, inject):
    env.reset(seed=0)
    before, *_ = env.step(np.zeros(8))
    inject(env)
    obs, reward, terminated, truncated, info = env.step(np.zeros(8))
    assert terminated and info["sim_unstable"] and not info["is_success"] and reward == 0.0
    assert all(np.array_equal(obs[k], before[k]) for k in obs)  # the last valid observation, never NaN
    obs, info = env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.zeros(8))
    assert not terminated and not info["sim_unstable"] and all(np.isfinite(v).all() for v in obs.values())


def test_non_finite_action_ends_episode_as_failure(env):
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.full(8, np.nan))
    assert terminated and info["sim_unstable"] and not info["is_success"]


def test_exception_inside_robosuite_ends_episode(env, monkeypatch):
    env.reset(seed=0)

    def broken_step(action):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(env.robosuite_env, "step", broken_step)
    _, _, terminated, _, info = env.step(np.zeros(8))
    assert terminated and info["sim_unstable"]


def test_episode_is_truncated_at_episode_length():
    env = RobosuiteGraphEnv("Lift", episode_length=3, render_mode=None)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(8))[3] for _ in range(3)]
        assert flags == [False, False, True] and env._max_episode_steps == 3
    finally:
        env.close()


# --- milestones -----------------------------------------------------------------------------------------------
def _logged_milestones(caplog) -> list[dict]:
    return logged_episodes(record.getMessage() for record in caplog.records)


def test_each_ended_episode_logs_its_milestones_once(env, dataset, episodes, lift_dataset, caplog):
    """A replayed demo logs (and keeps as ``last_episode_milestones``) the steps it grasped and lifted the cube at,
    when it succeeds; an episode that ends unstable logs its own line, and stepping an ended episode logs nothing
    more."""
    caplog.set_level(logging.INFO, logger="lerobot_graphdiff.envs.robosuite_env")
    episode_index, demo_name = episodes[0]
    with RobomimicFile(lift_dataset.source) as source:
        demo = source.read_demo(demo_name)
    actions = dataset.hf_dataset.select(list(_episode_rows(dataset, episode_index)))[ACTION]
    env.reset_to_state(demo.states[0], model_xml=demo.model_file)
    # the step whose `terminated` says success (every converted Lift demo succeeds in replay)
    success_step = next(step for step, action in enumerate(actions, start=1) if env.step(np.asarray(action))[2])
    env.step(np.zeros(8))
    (reached,) = _logged_milestones(caplog)
    assert 0 < reached["cube_grasped"] < reached["success"] == success_step, reached
    assert env.last_episode_milestones == reached  # what graphdiff-trace reads

    env.reset(seed=0)
    assert env.last_episode_milestones is None  # an episode runs
    env.step(np.full(8, np.nan))
    env.step(np.zeros(8))
    assert _logged_milestones(caplog)[1:] == [{"cube_grasped": None, "success": None}]
    assert env.last_episode_milestones == {"cube_grasped": None, "success": None}


# --- seeds ----------------------------------------------------------------------------------------------------
def test_seeds_give_reproducible_initial_states():
    env, other = RobosuiteGraphEnv("Lift", render_mode=None), RobosuiteGraphEnv("Lift", render_mode=None)
    try:
        global_state = np.random.get_state()[1].copy()
        first, _ = env.reset(seed=7)
        for _ in range(5):
            env.step(np.ones(8))
        again, _ = env.reset(seed=7)
        in_other, _ = other.reset(seed=7)
        different, _ = env.reset(seed=8)
        for key in first:
            np.testing.assert_array_equal(first[key], again[key])
            np.testing.assert_array_equal(first[key], in_other[key])
        assert not np.allclose(first["environment_state"][:2], different["environment_state"][:2])
        np.testing.assert_array_equal(np.random.get_state()[1], global_state)  # robosuite's draws are contained
    finally:
        env.close()
        other.close()


# --- vector envs ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("use_async", [False, True], ids=["sync", "async"])
def test_vector_envs(use_async):
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION, preprocess_observation

    config = RobosuiteEnvConfig(task="Lift", episode_length=5, visualization_width=64, visualization_height=48)
    envs = config.create_envs(n_envs=2, use_async_envs=use_async)
    vec = envs["Lift"][0]
    try:
        assert isinstance(vec, gym.vector.AsyncVectorEnv if use_async else gym.vector.SyncVectorEnv)
        obs, _ = vec.reset(seed=[3, 4], options={NEW_ROLLOUT_OPTION: True})
        single_env = RobosuiteGraphEnv("Lift", render_mode=None)
        single, _ = single_env.reset(seed=3)
        single_env.close()
        for key in single:
            np.testing.assert_array_equal(obs[key][0], single[key])
        policy_obs = preprocess_observation(obs)
        assert {k: tuple(v.shape) for k, v in policy_obs.items()} == {
            "observation.state": (2, 9),
            "observation.environment_state": (2, 9),
            "observation.graph.node_positions": (2, 10, 3),
            "observation.graph.node_features": (2, 10, 7),
        }
        assert vec.call("_max_episode_steps") == (5, 5)
        assert vec.call("task_description") == (SPEC.description,) * 2
        frames = np.stack(vec.call("render"))
        assert frames.shape == (2, 48, 64, 3) and frames.dtype == np.uint8
        truncated = np.zeros(2, dtype=bool)
        for _ in range(5):
            _, _, terminated, truncated, info = vec.step(np.zeros((2, 8), dtype=np.float32))
            assert not terminated.any() and not info["sim_unstable"].any()
        assert truncated.all()
    finally:
        vec.close()


def test_unstable_sub_env_does_not_stop_the_others():
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION

    vec = RobosuiteEnvConfig(task="Lift", render_mode=None).create_envs(n_envs=2)["Lift"][0]
    try:
        vec.reset(seed=[0, 1], options={NEW_ROLLOUT_OPTION: True})
        vec.envs[0].unwrapped.sim.data.qvel[:] = 1e12
        _, _, terminated, _, info = vec.step(np.zeros((2, 8), dtype=np.float32))
        assert terminated.tolist() == [True, False] and info["sim_unstable"].tolist() == [True, False]
        for _ in range(3):
            _, _, terminated, _, info = vec.step(np.zeros((2, 8), dtype=np.float32))
            assert not terminated[1] and not info["sim_unstable"][1]
    finally:
        vec.close()


# --- rendering ------------------------------------------------------------------------------------------------
def test_render_returns_upright_uint8_frames():
    """Compared with robosuite's own renderer (whose rows are bottom-up) on the same state."""
    from lerobot_graphdiff.sim.make import JOINT_VELOCITY, make_task_env

    env = RobosuiteGraphEnv("Lift", visualization_width=96, visualization_height=64)
    reference = make_task_env("Lift", JOINT_VELOCITY, render=True)
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 0
        assert env.metadata["render_fps"] == 20
        reference.reset()
        reference.sim.set_state_from_flattened(env.sim.get_state().flatten())
        reference.sim.forward()
        bottom_up = reference.sim.render(96, 64, camera_name="frontview").astype(np.float64)
        upright_error = np.abs(frame - bottom_up[::-1]).mean()
        assert upright_error < 10 < np.abs(frame - bottom_up).mean()
    finally:
        env.close()
        reference.close()
    with pytest.raises(RuntimeError, match="render_mode"):
        RobosuiteGraphEnv("Lift", render_mode=None).render()


def test_default_resets_resample_object_sizes_as_the_demos():
    """The default (env class and ``--env.type=robosuite``) is the demos' distribution; hard_reset=False keeps one."""
    assert RobosuiteEnvConfig(task="Lift").gym_kwargs["hard_reset"] is True

    def cube_sizes(**kwargs) -> list[tuple[float, ...]]:
        env = RobosuiteGraphEnv("Lift", render_mode=None, **kwargs)
        try:
            return [tuple(env.reset(seed=seed) and env.robosuite_env.cube.size) for seed in (0, 1, 0)]
        finally:
            env.close()

    first, second, again = cube_sizes()
    assert first != second and first == again
    assert len(set(cube_sizes(hard_reset=False))) == 1


def test_square_has_one_object_distribution():
    """NutAssemblySquare's nut and pegs have fixed sizes: a hard reset re-samples nothing, so its two evaluation
    distributions are the same episodes (README, docs/results.md: each Square pair of figures is one measurement)."""
    envs = [RobosuiteGraphEnv("NutAssemblySquare", render_mode=None, hard_reset=hard) for hard in (True, False)]
    try:
        for seed in (1000, 1001):
            hard, soft = (env.reset(seed=seed)[0] for env in envs)
            for key in hard:
                np.testing.assert_array_equal(hard[key], soft[key])
        np.testing.assert_array_equal(envs[0].sim.model.geom_size, envs[1].sim.model.geom_size)
    finally:
        for env in envs:
            env.close()


def test_render_follows_hard_resets():
    """A hard reset replaces robosuite's model; the renderer must follow it, and seeds must still hold."""
    env = RobosuiteGraphEnv("Lift", visualization_width=32, visualization_height=32, hard_reset=True)
    try:
        first, _ = env.reset(seed=5)
        frame = env.render()
        model = env.sim.model
        again, _ = env.reset(seed=5)
        assert env.sim.model is not model
        np.testing.assert_array_equal(env.render(), frame)
        np.testing.assert_array_equal(first["environment_state"], again["environment_state"])
    finally:
        env.close()
