"""Graph encoder, FiLM and diffusion-step embedding."""

import pytest
import torch

from lerobot_graphdiff.graph.spec import EdgeType, get_task_spec
from lerobot_graphdiff.nn import (
    DiffusionStepEncoder,
    FiLMGenerator,
    GraphEncoder,
    GraphStructure,
    MessageGeometry,
    apply_film,
    sinusoidal_embedding,
)


def _encoder(spec):
    torch.manual_seed(0)
    return GraphEncoder(
        feature_dim=7,
        hidden_dim=32,
        num_layers=2,
        num_node_ids=30,
        node_id_dim=8,
        num_edge_types=len(EdgeType),
        edge_dim=8,
        num_coord_channels=2,
    )


def _batch(spec, batch=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(batch, spec.num_nodes, 7, generator=g),
        torch.randn(batch, spec.num_nodes, 2, 3, generator=g),
    )


def test_film_parameters_are_per_graph():
    """Changing graph b's observation changes only graph b's FiLM parameters (the reference mixed them)."""
    spec = get_task_spec("Lift")
    enc = _encoder(spec)
    film = FiLMGenerator(graph_dim=32, hidden_dim=32, num_layers=3, condition_dim=16)
    graph = GraphStructure(torch.as_tensor(spec.edge_index), spec.num_nodes)
    ids, types = torch.arange(spec.num_nodes), torch.as_tensor(spec.edge_types)
    features, coords = _batch(spec)
    condition = torch.randn(4, 16)
    film_a = film(enc(features, coords, ids, types, graph).graph, condition)
    features2, coords2 = features.clone(), coords.clone()
    features2[2] += 1.0
    coords2[2] *= 3.0
    film_b = film(enc(features2, coords2, ids, types, graph).graph, condition)
    assert film_a.scale.shape == (4, 3, 32) and film_a.bias.shape == (4, 3, 32)
    others = [0, 1, 3]
    torch.testing.assert_close(film_a.scale[others], film_b.scale[others])
    torch.testing.assert_close(film_a.bias[others], film_b.bias[others])
    assert (film_a.scale[2] - film_b.scale[2]).abs().max() > 1e-4
    # each layer gets its own parameters
    assert (film_a.scale[:, 0] - film_a.scale[:, 1]).abs().max() > 1e-4
    with pytest.raises(ValueError, match="condition_dim=16"):
        film(film_a.scale[:, 0])


def test_shared_defaults_equal_the_policies_defaults():
    """The nn defaults are what the policies use: direction-aware messages."""
    from lerobot_graphdiff.policies.graphddpm.configuration_graphddpm import GraphDDPMConfig

    assert GraphDDPMConfig().message_geometry() == MessageGeometry()


def test_apply_film_modulates_each_graph_with_its_own_parameters():
    h = torch.ones(2, 5, 4)
    scale = torch.tensor([[1.0] * 4, [-1.0] * 4])
    bias = torch.tensor([[0.5] * 4, [0.0] * 4])
    out = apply_film(h, scale, bias)
    assert torch.equal(out[0], torch.full((5, 4), 2.5)) and torch.equal(out[1], torch.zeros(5, 4))


def test_encoder_runs_on_any_graph_size_and_pools_with_mask():
    for task in ("Lift", "TwoArmTransport"):
        spec = get_task_spec(task)
        enc = _encoder(spec)
        graph = GraphStructure(torch.as_tensor(spec.edge_index), spec.num_nodes)
        features, coords = _batch(spec, batch=2)
        out = enc(features, coords, torch.arange(spec.num_nodes), torch.as_tensor(spec.edge_types), graph)
        assert out.nodes.shape == (2, spec.num_nodes, 32) and out.graph.shape == (2, 32)
        assert out.coords.shape == coords.shape


def test_padded_graph_matches_unpadded_graph():
    """A Lift graph padded with two extra masked nodes encodes exactly like the plain Lift graph."""
    spec = get_task_spec("Lift")
    enc = _encoder(spec)
    n = spec.num_nodes
    features, coords = _batch(spec, batch=2)
    ids, types = torch.arange(n), torch.as_tensor(spec.edge_types)
    plain = enc(features, coords, ids, types, GraphStructure(torch.as_tensor(spec.edge_index), n))
    pad_features = torch.cat([features, torch.randn(2, 2, 7)], dim=1)
    pad_coords = torch.cat([coords, torch.randn(2, 2, 2, 3)], dim=1)
    # padding nodes get edges to node 0, which must carry nothing
    extra = torch.tensor([[n, 0, n + 1, 0], [0, n, 0, n + 1]])
    edge_index = torch.cat([torch.as_tensor(spec.edge_index), extra], dim=1)
    mask = torch.ones(2, n + 2, dtype=torch.bool)
    mask[:, n:] = False
    padded = enc(
        pad_features,
        pad_coords,
        torch.arange(n + 2),
        torch.cat([types, torch.zeros(4, dtype=torch.long)]),
        GraphStructure(edge_index, n + 2, node_mask=mask),
    )
    torch.testing.assert_close(padded.nodes[:, :n], plain.nodes, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(padded.graph, plain.graph, rtol=1e-5, atol=1e-5)


def test_diffusion_step_embedding():
    emb = sinusoidal_embedding(torch.tensor([0, 1, 50]), 16)
    assert emb.shape == (3, 16)
    torch.testing.assert_close(emb[0], torch.cat([torch.zeros(8), torch.ones(8)]))
    assert (emb[1] - emb[2]).abs().max() > 0.1
    encoder = DiffusionStepEncoder(32)
    assert encoder(torch.tensor([3, 7])).shape == (2, 32)
