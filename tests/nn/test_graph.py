"""GraphStructure's dense incidence products equal the index-based gathers and the per-node means they replace."""

import pytest
import torch

from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.nn import GraphStructure


def _reference_mean(edge_values: torch.Tensor, target: torch.Tensor, num_nodes: int, edge_weight=None):
    """Mean over incoming edges by explicit loops (edge_weight (B, E): 0 drops an edge)."""
    b = edge_values.shape[0]
    out = torch.zeros((b, num_nodes) + edge_values.shape[2:], dtype=edge_values.dtype)
    for batch in range(b):
        for node in range(num_nodes):
            incoming = [e for e in range(len(target)) if target[e] == node]
            if edge_weight is not None:
                incoming = [e for e in incoming if edge_weight[batch, e] > 0]
            if incoming:
                out[batch, node] = edge_values[batch, incoming].mean(0)
    return out


@pytest.mark.parametrize("task", ["Lift", "TwoArmTransport"])
def test_gathers_and_mean_match_indexing(task):
    spec = get_task_spec(task)
    graph = GraphStructure(torch.as_tensor(spec.edge_index), spec.num_nodes)
    g = torch.Generator().manual_seed(0)
    nodes = torch.randn(3, spec.num_nodes, 2, 3, generator=g, dtype=torch.float64)  # (B, N, C, 3)
    torch.testing.assert_close(graph.at_sources(nodes), nodes[:, graph.source])
    torch.testing.assert_close(graph.at_targets(nodes), nodes[:, graph.target])
    torch.testing.assert_close(graph.relative(nodes), nodes[:, graph.target] - nodes[:, graph.source])
    edges = torch.randn(3, graph.edge_index.shape[1], 5, generator=g, dtype=torch.float64)
    torch.testing.assert_close(graph.aggregate(edges), _reference_mean(edges, graph.target, spec.num_nodes))


def test_masked_mean_ignores_edges_of_padded_nodes():
    spec = get_task_spec("Lift")
    mask = torch.ones(2, spec.num_nodes, dtype=torch.bool)
    mask[1, -1] = False  # second graph: the cube is padding
    graph = GraphStructure(torch.as_tensor(spec.edge_index), spec.num_nodes, node_mask=mask)
    edges = torch.randn(2, graph.edge_index.shape[1], 4, dtype=torch.float64)
    touches_cube = (graph.source == spec.num_nodes - 1) | (graph.target == spec.num_nodes - 1)
    weight = torch.ones(2, len(graph.target))
    weight[1, touches_cube] = 0.0
    expected = _reference_mean(edges, graph.target, spec.num_nodes, edge_weight=weight)
    torch.testing.assert_close(graph.aggregate(edges), expected)
    unmasked = GraphStructure(graph.edge_index, spec.num_nodes).aggregate(edges)
    torch.testing.assert_close(unmasked[0], expected[0])
    assert not torch.allclose(unmasked[1], expected[1])  # the mask did change the padded graph's means


def test_gradients_flow_through_the_products():
    spec = get_task_spec("Lift")
    graph = GraphStructure(torch.as_tensor(spec.edge_index), spec.num_nodes)
    nodes = torch.randn(2, spec.num_nodes, 3, dtype=torch.float64, requires_grad=True)
    graph.aggregate(graph.relative(nodes)).pow(2).sum().backward()
    reference = nodes.detach().clone().requires_grad_(True)
    _reference_mean(reference[:, graph.target] - reference[:, graph.source], graph.target, spec.num_nodes).pow(
        2
    ).sum().backward()
    torch.testing.assert_close(nodes.grad, reference.grad)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_relative_positions_are_exact_under_autocast(dtype):
    """Two nodes 1 mm apart at ~1.23 units: a half-precision product would round both before subtracting."""
    graph = GraphStructure(torch.tensor([[0, 1], [1, 0]]), 2)
    x = torch.tensor([[[1.2345, 0.5, -0.7], [1.2355, 0.5, -0.7]]])  # (B, N, 3)
    with torch.autocast("cpu", dtype=dtype):
        relative = graph.relative(x)
    assert relative.dtype == torch.float32
    torch.testing.assert_close(relative, x[:, graph.target] - x[:, graph.source], rtol=0, atol=1e-7)
