from __future__ import annotations

import math

import pytest
import torch

from trtm_bench.cloth.templates import square
from trtm_bench.model import (GNNConfig, LossWeights, ResNet, TemplateGNN, chamfer_loss, edge_length_loss,
                              grid_rotations, keypoint_loss, reindex_to_closest_rotation, silhouette_loss,
                              template_graph, total_loss, vertex_loss)
from trtm_bench.model.gnn import scatter_softmax

TINY = GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16, encoder_hidden=32,
                 decoder_hidden=16, steps=2)


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return TemplateGNN(TINY)


@pytest.mark.parametrize("depth", [18, 34])
def test_resnet_shapes_and_gradients(depth):
    net = ResNet(depth, width=8)
    x = torch.rand(2, 1, 32, 32, requires_grad=True)
    y = net(x)
    assert y.shape == (2, 64)
    y.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    assert all(p.grad is not None for p in net.parameters())
    with pytest.raises(ValueError):
        ResNet(50)


def test_template_graph():
    pos, s, r = template_graph(square())
    assert pos.shape == (441, 3) and s.shape == r.shape == (1680,)
    assert torch.allclose(pos[0], torch.tensor([-1.0, -1.0, 0.0])) and torch.allclose(pos[440], torch.tensor([1.0, 1.0, 0.0]))
    assert torch.allclose((pos[s] - pos[r]).norm(dim=-1), torch.full((1680,), 0.1))
    # every undirected edge appears in both directions
    assert set(zip(s.tolist(), r.tolist())) == set(zip(r.tolist(), s.tolist()))


def test_gnn_shapes_and_gradients(tiny):
    x = torch.rand(2, 1, 32, 32)
    out, att = tiny(x, return_attention=True)
    assert out.shape == (2, 441, 3) and att.shape == (2, 2, 1680)
    out.abs().mean().backward()
    missing = [n for n, p in tiny.named_parameters() if p.grad is None]
    assert not missing
    assert all(torch.isfinite(p.grad).all() for p in tiny.parameters())
    tiny.zero_grad()
    with pytest.raises(ValueError):
        tiny(torch.rand(2, 3, 32, 32))


def test_attention_sums_to_one_per_receiver(tiny):
    with torch.no_grad():
        _, att = tiny(torch.rand(3, 1, 32, 32), return_attention=True)
    r = tiny.receivers
    sums = torch.zeros(2, 3, 441).index_add_(2, r, att)
    assert torch.allclose(sums, torch.ones_like(sums), atol=1e-5)
    assert (att > 0).all()


def test_scatter_softmax_matches_dense():
    logits = torch.tensor([[1.0, 2.0, 3.0, 50.0, -1.0]])
    index = torch.tensor([0, 0, 1, 1, 0])
    w = scatter_softmax(logits, index, 2)
    a = torch.softmax(torch.tensor([1.0, 2.0, -1.0]), 0)
    b = torch.softmax(torch.tensor([3.0, 50.0]), 0)
    assert torch.allclose(w[0], torch.stack([a[0], a[1], b[0], b[1], a[2]]), atol=1e-6)


def test_no_attention_is_uniform():
    torch.manual_seed(0)
    net = TemplateGNN(GNNConfig(**{**TINY.__dict__, "attention": False}))
    with torch.no_grad():
        out, att = net(torch.rand(2, 1, 32, 32), return_attention=True)
    deg = torch.bincount(net.receivers, minlength=441).float()
    assert out.shape == (2, 441, 3)
    assert torch.allclose(att, (1.0 / deg[net.receivers]).expand_as(att))
    assert set(deg.tolist()) == {2.0, 3.0, 4.0}
    assert not any("att" in n for n, _ in net.named_parameters())


def test_vertex_and_keypoint_losses_hand_computed():
    pred = torch.zeros(1, 441, 3)
    tgt = torch.zeros(1, 441, 3)
    tgt[0, 0] = torch.tensor([1.0, -2.0, 3.0])  # keypoint 0, L1 6
    tgt[0, 5] = torch.tensor([0.5, 0.0, 0.0])   # not a keypoint
    assert vertex_loss(pred, tgt).item() == pytest.approx(6.5 / 441)
    assert vertex_loss(pred, tgt, coordinate_mean=True).item() == pytest.approx(6.5 / 441 / 3)
    kp = torch.tensor(square().keypoints)
    assert keypoint_loss(pred, tgt, kp).item() == pytest.approx(6.0 / 9)


def test_chamfer_loss_hand_computed():
    pred = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    pts = torch.tensor([[[0.0, 0.0, 2.0], [1.5, 0.0, 0.0], [9.0, 9.0, 9.0]]])
    # nearest squared distances: 4, 0.25 (the third point is padding)
    mask = torch.tensor([[True, True, False]])
    assert chamfer_loss(pts, pred, mask).item() == pytest.approx(2.125)
    assert chamfer_loss(pts[:, :2], pred).item() == pytest.approx(2.125)


def test_edge_length_loss_hand_computed():
    ref = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    pred = torch.tensor([[[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 1.0]]])
    edges = torch.tensor([[0, 1], [1, 2]])
    # lengths 5 vs 1 and 1 vs 1
    assert edge_length_loss(pred, ref, edges).item() == pytest.approx(2.0)
    assert edge_length_loss(pred, ref.unsqueeze(0), edges).item() == pytest.approx(2.0)


def test_silhouette_loss_hand_computed():
    # One huge triangle covers the whole 4x4 image: predicted silhouette ~1 everywhere.
    tri = torch.tensor([[[-100.0, -100.0, 0.0], [100.0, -100.0, 0.0], [0.0, 100.0, 0.0]]])
    faces = torch.tensor([[0, 1, 2]])
    tgt = torch.zeros(1, 4, 4)
    tgt[0, :2, :2] = 1.0  # 4 of 16 pixels
    assert silhouette_loss(tri, tgt, faces, pixel=1.0, sigma=0.01).item() == pytest.approx(12 / 4, abs=1e-4)
    far = tri + torch.tensor([1000.0, 0.0, 0.0])
    assert silhouette_loss(far, tgt, faces, pixel=1.0, sigma=0.01).item() == pytest.approx(1.0, abs=1e-4)
    # scale maps template units to metres
    assert silhouette_loss(tri / 10, tgt, faces, pixel=1.0, sigma=0.01, scale=10.0).item() == pytest.approx(3.0, abs=1e-4)


def test_silhouette_loss_has_gradients():
    t = square(0.3, 5)
    pred = torch.tensor(t.vertices_rest[None] / 0.15, dtype=torch.float32, requires_grad=True)
    tgt = torch.zeros(1, 16, 16)
    tgt[0, 4:12, 4:12] = 1.0
    loss = silhouette_loss(pred, tgt, torch.tensor(t.faces), pixel=0.03, scale=0.15, sigma=1.0)
    loss.backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0


def test_total_loss_weights_and_switches():
    t = square()
    pos, _, _ = template_graph(t)
    tgt = pos.unsqueeze(0)
    pred = (tgt * 1.1).requires_grad_(True)
    kp = torch.tensor(t.keypoints)
    edges = torch.tensor(t.structural_edges)
    w = LossWeights(silhouette=0.0, chamfer=0.0)
    total, terms = total_loss(pred, tgt, keypoints=kp, edges=edges, weights=w)
    assert set(terms) == {"vertex", "keypoint", "regularizer"}
    expect = vertex_loss(pred, tgt) + keypoint_loss(pred, tgt, kp) + edge_length_loss(pred, tgt, edges)
    assert total.item() == pytest.approx(expect.item())
    assert terms["regularizer"].item() == pytest.approx(0.01, rel=1e-4)  # 0.1 * 10% longer
    total.backward()
    assert pred.grad is not None
    # all on: chamfer and silhouette contribute with weight 0.5
    pts = tgt[:, ::7].clone()
    sil = torch.ones(1, 16, 16)
    total2, terms2 = total_loss(pred, tgt, keypoints=kp, edges=edges, faces=torch.tensor(t.faces),
                                target_silhouette=sil, pixel=0.02, scale=0.15, points=pts)
    assert set(terms2) == {"vertex", "keypoint", "silhouette", "chamfer", "regularizer"}
    expect2 = (terms2["vertex"] + terms2["keypoint"] + 0.5 * terms2["silhouette"] + 0.5 * terms2["chamfer"]
               + terms2["regularizer"])
    assert total2.item() == pytest.approx(expect2.item())
    with pytest.raises(ValueError, match="chamfer"):
        total_loss(pred, tgt, keypoints=kp, edges=edges, weights=LossWeights(silhouette=0.0))
    only_vertex, t3 = total_loss(pred, tgt, weights=LossWeights(0.0, 0.0, 0.0, 0.0, 0.0))
    assert t3 == {} and only_vertex.item() == 0.0


def test_grid_rotations_are_a_group():
    rots = grid_rotations(21)
    assert rots.shape == (4, 441)
    assert torch.equal(rots[0], torch.arange(441))
    for k in range(4):
        assert torch.equal(torch.sort(rots[k]).values, torch.arange(441))
    # applying the 90-degree re-indexing twice gives the 180-degree one
    assert torch.equal(rots[1][rots[1]], rots[2])
    # keypoints map to keypoints, the centre stays
    kp = set(square().keypoints.tolist())
    assert all(set(rots[k][list(kp)].tolist()) == kp for k in range(4))
    assert all(rots[k][220] == 220 for k in range(4))


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_reindex_picks_the_rotation_of_a_rotated_template(k):
    pos, _, _ = template_graph(square())
    a = k * math.pi / 2 + 0.2  # plus a small extra twist
    rot = torch.tensor([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    gt = (pos @ rot.T).unsqueeze(0)
    gt = torch.cat([gt, pos.unsqueeze(0)])  # second sample: already aligned
    out, ks = reindex_to_closest_rotation(gt, pos[:, :2])
    assert ks[1].item() == 0 and torch.equal(out[1], pos)
    # undoing the twist gives back the template exactly
    untwist = torch.tensor([[math.cos(-0.2), -math.sin(-0.2), 0.0], [math.sin(-0.2), math.cos(-0.2), 0.0], [0.0, 0.0, 1.0]])
    assert torch.allclose(out[0] @ untwist.T, pos, atol=1e-5)
    # the chosen rotation is the one that undoes k quarter turns
    assert torch.equal(out[0], gt[0][grid_rotations(21)[ks[0]]])


def test_a_few_optimiser_steps_lower_the_loss():
    torch.manual_seed(0)
    net = TemplateGNN(TINY)
    x = torch.rand(4, 1, 32, 32)
    pos, _, _ = template_graph(net.template)
    y = pos.unsqueeze(0) * (0.5 + torch.rand(4, 1, 3)) + 0.2 * torch.randn(4, 1, 3)  # learnable targets
    kp = torch.tensor(net.template.keypoints)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    w = LossWeights(keypoint=0.1, silhouette=0.0, chamfer=0.0, regularizer=0.0)
    losses = []
    for _ in range(20):
        opt.zero_grad()
        loss, _ = total_loss(net(x), y, keypoints=kp, weights=w)
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0]
