"""E(3) equivariance and numerical safety of the EGCL layer, on the real task topologies."""

import pytest
import torch

from lerobot_graphdiff.graph.spec import get_task_spec
from lerobot_graphdiff.nn import EGCL, GraphStructure, MessageGeometry


def _random_orthogonal(reflect: bool, generator: torch.Generator) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=generator, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    if reflect:
        q = q @ torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))
    return q


def _inputs(task: str, batch: int = 3, channels: int = 2, dim: int = 32, seed: int = 0):
    spec = get_task_spec(task)
    g = torch.Generator().manual_seed(seed)
    graph = GraphStructure(torch.as_tensor(spec.edge_index), spec.num_nodes)
    h = torch.randn(batch, spec.num_nodes, dim, generator=g, dtype=torch.float64)
    x = torch.randn(batch, spec.num_nodes, channels, 3, generator=g, dtype=torch.float64)
    edge_attr = torch.randn(graph.edge_index.shape[1], 8, generator=g, dtype=torch.float64)
    geometry = MessageGeometry(edge_directions=False)  # distances only: the E(3)-invariant messages
    layer = EGCL(dim, 8, num_coord_channels=channels, update_coords=True, geometry=geometry).double()
    # The gain-0.001 init makes coordinate updates tiny; scale them up so the test can see a wrong transform.
    with torch.no_grad():
        layer.coord_mlp[-1].weight.mul_(1000.0)
    return layer, h, x, edge_attr, graph


@pytest.mark.parametrize("task", ["Lift", "TwoArmTransport"])
@pytest.mark.parametrize("reflect", [False, True])
def test_egcl_is_e3_equivariant(task, reflect):
    layer, h, x, edge_attr, graph = _inputs(task)
    g = torch.Generator().manual_seed(1)
    rotation = _random_orthogonal(reflect, g)
    translation = torch.randn(3, generator=g, dtype=torch.float64) * 5.0
    h_out, x_out = layer(h, x, edge_attr, graph)
    h_t, x_t = layer(h, x @ rotation.T + translation, edge_attr, graph)
    assert not torch.allclose(x_out, x), "coordinates were not updated: the test would prove nothing"
    torch.testing.assert_close(h_t, h_out, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(x_t, x_out @ rotation.T + translation, rtol=1e-9, atol=1e-9)


def test_egcl_features_depend_on_geometry():
    """Invariance must not come from ignoring the coordinates."""
    layer, h, x, edge_attr, graph = _inputs("Lift")
    h_a, _ = layer(h, x, edge_attr, graph)
    h_b, _ = layer(h, x * 2.0, edge_attr, graph)
    assert (h_a - h_b).abs().max() > 1e-3


def test_egcl_coinciding_nodes_are_finite():
    layer, h, x, edge_attr, graph = _inputs("Lift", channels=1)
    layer = layer.float()
    h, edge_attr = h.float().requires_grad_(), edge_attr.float()
    x = torch.zeros(h.shape[0], h.shape[1], 1, 3, requires_grad=True)  # every node at the same point
    h_out, x_out = layer(h, x, edge_attr, graph)
    (h_out.sum() + x_out.sum()).backward()
    assert torch.isfinite(h_out).all() and torch.isfinite(x_out).all()
    assert torch.isfinite(x.grad).all() and torch.isfinite(h.grad).all()
    assert all(torch.isfinite(p.grad).all() for p in layer.parameters() if p.grad is not None)


def test_node_mask_isolates_padded_nodes():
    """A padded node (mask False) neither sends messages nor changes the real nodes' outputs."""
    layer, h, x, edge_attr, graph = _inputs("Lift", batch=2)
    mask = torch.ones(2, graph.num_nodes, dtype=torch.bool)
    mask[:, -1] = False  # the cube node is padding
    masked = GraphStructure(graph.edge_index, graph.num_nodes, node_mask=mask)
    h_a, x_a = layer(h, x, edge_attr, masked)
    h2, x2 = h.clone(), x.clone()
    h2[:, -1] += 10.0
    x2[:, -1] += 10.0
    h_b, x_b = layer(h2, x2, edge_attr, masked)
    torch.testing.assert_close(h_a[:, :-1], h_b[:, :-1])
    torch.testing.assert_close(x_a[:, :-1], x_b[:, :-1])
    assert (h_b[:, -1] == 0).all()
    # without the mask the cube does influence the fingers it is connected to
    h_c, _ = layer(h2, x2, edge_attr, graph)
    h_d, _ = layer(h, x, edge_attr, graph)
    assert (h_c[:, :-1] - h_d[:, :-1]).abs().max() > 1e-3


def test_messages_flow_in_both_edge_directions():
    """Each node's output depends on its chain neighbours on both sides."""
    layer, h, x, edge_attr, graph = _inputs("Lift", batch=1)
    h_ref, _ = layer(h, x, edge_attr, graph)
    for neighbour in (2, 4):  # node 3 (joint4) has neighbours joint3 and joint5
        h2 = h.clone()
        h2[:, neighbour] += 1.0
        h_out, _ = layer(h2, x, edge_attr, graph)
        assert (h_out[:, 3] - h_ref[:, 3]).abs().max() > 1e-6


def test_edge_directions_keep_translation_invariance_and_tell_mirror_images_apart():
    """Distances alone give a scene and its mirror image the same features; direction-aware messages do not,
    and stay invariant (h) / equivariant (x) to translations."""
    _, h, x, edge_attr, graph = _inputs("Lift")
    torch.manual_seed(0)
    plain = EGCL(h.shape[-1], 8, num_coord_channels=x.shape[-2], geometry=MessageGeometry(edge_directions=False))
    plain = plain.double()
    directed = EGCL(h.shape[-1], 8, num_coord_channels=x.shape[-2], update_coords=True).double()  # default geometry
    mirror = torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(plain(h, x @ mirror, edge_attr, graph)[0], plain(h, x, edge_attr, graph)[0])
    h_out, x_out = directed(h, x, edge_attr, graph)
    assert (directed(h, x @ mirror, edge_attr, graph)[0] - h_out).abs().max() > 1e-3
    shift = torch.tensor([0.3, -2.0, 1.0], dtype=torch.float64)
    h_t, x_t = directed(h, x + shift, edge_attr, graph)
    torch.testing.assert_close(h_t, h_out, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(x_t, x_out + shift, rtol=1e-9, atol=1e-9)


def test_copies_sharing_coordinates_equal_the_repeated_coordinates():
    """``copies=S``: S consecutive feature graphs per coordinate set give what repeating the coordinates S times
    gives, gradients included, and a coordinate-updating layer refuses shared coordinates."""
    g = torch.Generator().manual_seed(2)
    spec = get_task_spec("TwoArmTransport")
    graph = GraphStructure(torch.as_tensor(spec.edge_index), spec.num_nodes)
    layer = EGCL(16, 4, num_coord_channels=2, update_coords=False, geometry=MessageGeometry()).double()
    copies = 3
    h = torch.randn(2 * copies, spec.num_nodes, 16, generator=g, dtype=torch.float64, requires_grad=True)
    x = torch.randn(2, spec.num_nodes, 2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    edge_attr = torch.randn(graph.edge_index.shape[1], 4, generator=g, dtype=torch.float64)
    shared, _ = layer(h, x, edge_attr, graph, copies=copies)
    repeated, _ = layer(h, x.repeat_interleave(copies, 0), edge_attr, graph)
    torch.testing.assert_close(shared, repeated, rtol=1e-12, atol=1e-12)
    weights = torch.randn(shared.shape, generator=g, dtype=torch.float64)
    shared_grads = torch.autograd.grad((shared * weights).sum(), (h, x))
    repeated_grads = torch.autograd.grad((repeated * weights).sum(), (h, x))
    for a, b in zip(shared_grads, repeated_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    assert shared_grads[1].abs().max() > 0  # the coordinates' gradient flows through the shared terms
    with pytest.raises(ValueError, match="graphs"):
        layer(h, x, edge_attr, graph, copies=2)
    updating = EGCL(16, 4, num_coord_channels=2, update_coords=True).double()
    with pytest.raises(ValueError, match="cannot update"):
        updating(h, x, edge_attr, graph, copies=copies)
