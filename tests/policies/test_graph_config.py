"""GraphPolicyConfig: fields derived from the time layout, on a real Lift dataset."""

from __future__ import annotations

import json

import pytest
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.sampler import EpisodeAwareSampler

from lerobot_graphdiff.graph.features import OBS_ENV_STATE, OBS_NODE_FEATURES, OBS_NODE_POSITIONS, OBS_STATE
from lerobot_graphdiff.graph.spec import TOPOLOGY_VERSION, get_task_spec
from lerobot_graphdiff.policies.argg.configuration_argg import ARGGConfig
from lerobot_graphdiff.policies.graph_model import make_noise_scheduler
from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig


@pytest.mark.parametrize("config_class", [GraphDDPMConfig, ARGGConfig])
@pytest.mark.parametrize(
    ("horizon", "n_action_steps", "n_obs_steps", "expected"), [(16, 8, 2, 7), (16, 15, 2, 0), (8, 4, 1, 4)]
)
def test_drop_n_last_frames_is_derived_as_lerobot_diffusion(
    config_class, horizon, n_action_steps, n_obs_steps, expected
):
    config = config_class(horizon=horizon, n_action_steps=n_action_steps, n_obs_steps=n_obs_steps)
    assert config.drop_n_last_frames == expected
    assert config_class(horizon=16, n_action_steps=15, drop_n_last_frames=3).drop_n_last_frames == 3
    with pytest.raises(ValueError, match="drop_n_last_frames"):
        config_class(drop_n_last_frames=-1)


def test_with_15_executed_actions_every_window_that_teaches_an_executed_action_is_sampled(lift_random_dataset):
    """The frames lerobot-train's sampler leaves out are exactly those whose executed chunk has no valid action.

    With horizon 16, 2 observation steps and 15 executed actions the executed chunk starts at the current frame,
    so every frame's window teaches at least its first executed action (the loss masks the padded rest): none
    may be dropped. The former constant 7 dropped the last 7 frames of each episode, valid windows all.
    """
    config = GraphDDPMConfig(horizon=16, n_action_steps=15, n_obs_steps=2)
    meta = lift_random_dataset.meta
    windowed = LeRobotDataset(
        lift_random_dataset.repo_id,
        root=lift_random_dataset.root,
        delta_timestamps=resolve_delta_timestamps(config, meta),
    )
    sampler = EpisodeAwareSampler(
        meta.episodes["dataset_from_index"],
        meta.episodes["dataset_to_index"],
        drop_n_last_frames=config.drop_n_last_frames,
        shuffle=False,
    )
    sampled = set(sampler)
    current = config.n_obs_steps - 1
    for index in range(len(windowed)):
        executed_pad = windowed[index]["action_is_pad"][current : current + config.n_action_steps]
        assert (index in sampled) == bool((~executed_pad).any()), index
    last_frames = [int(i) - 1 for i in meta.episodes["dataset_to_index"]]
    assert set(last_frames) <= sampled


@pytest.mark.parametrize("config_class", [GraphDDPMConfig, ARGGConfig])
def test_beta_ends_only_where_the_schedule_uses_them(config_class):
    with pytest.raises(ValueError, match="beta_start has no effect"):
        config_class(beta_start=0.001)
    config = config_class(beta_schedule="linear", beta_start=0.001, beta_end=0.05, num_train_timesteps=10)
    betas = make_noise_scheduler(config).betas
    assert betas[0].item() == pytest.approx(0.001) and betas[-1].item() == pytest.approx(0.05)
    assert make_noise_scheduler(config_class(beta_schedule="linear")).betas[0].item() == pytest.approx(1e-4)


@pytest.mark.parametrize("config_class", [GraphDDPMConfig, ARGGConfig])
def test_only_the_graph_columns_are_inputs(config_class, lift_random_dataset, build_policy, tmp_path):
    """The converted dataset's observation.state / environment_state are no inputs (nor normalised) of a graph
    policy, and no normalisation entry names a feature type the policy does not have."""
    config = config_class(hidden_dim=16, encoder_layers=1, device="cpu", push_to_hub=False)
    policy, _, _ = build_policy(config, lift_random_dataset)
    assert OBS_STATE in lift_random_dataset.meta.features and OBS_ENV_STATE in lift_random_dataset.meta.features
    assert list(policy.config.input_features) == [OBS_NODE_FEATURES, OBS_NODE_POSITIONS]
    used_types = {
        f.type.value for f in (*policy.config.input_features.values(), *policy.config.output_features.values())
    }
    assert set(policy.config.normalization_mapping) == used_types
    policy.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert sorted(saved["input_features"]) == sorted([OBS_NODE_FEATURES, OBS_NODE_POSITIONS])


@pytest.mark.parametrize("config_class", [GraphDDPMConfig, ARGGConfig])
@pytest.mark.parametrize(
    "offset, message", [(-1, "since then: 4: the square nut's node at its handle"), (1, "upgrade")]
)
def test_a_topology_of_another_version_is_refused_saying_what_changed(config_class, offset, message):
    topology = get_task_spec("NutAssemblySquare").to_dict()
    config_class(graph_topology=topology)  # the current version builds
    topology["version"] = TOPOLOGY_VERSION + offset
    with pytest.raises(ValueError, match=f"graph_topology is version {TOPOLOGY_VERSION + offset}.*{message}"):
        config_class(graph_topology=topology)
