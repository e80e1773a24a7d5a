"""RPE's own claims: kNN == full when K >= N, kNN == full restricted to the neighbours, geometry."""

from __future__ import annotations

import math

import pytest
import torch

from drope_traj.nn.attention import RPEAttention
from drope_traj.nn.attention import rpe as rpe_module
from drope_traj.nn.attention.rpe import nearest_keys, relative_pose, wrap_angle


def pair(k_neighbours: int) -> tuple[RPEAttention, RPEAttention]:
    torch.manual_seed(0)
    knn = RPEAttention(dim=32, num_heads=4, k_neighbours=k_neighbours, num_frequencies=8).double()
    full = RPEAttention(dim=32, num_heads=4, k_neighbours=None, num_frequencies=8).double()
    full.load_state_dict(knn.state_dict())
    return knn.eval(), full.eval()


def scene(b: int, n: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, n, 32, generator=g, dtype=torch.float64)
    pose = torch.cat(
        (
            torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 50,
            torch.rand(b, n, 1, generator=g, dtype=torch.float64) * 6,
        ),
        -1,
    )
    return x, pose


@pytest.mark.parametrize("k_neighbours", [9, 50])
def test_knn_equals_full_when_k_covers_all_keys(k_neighbours):
    knn, full = pair(k_neighbours)
    x, pose = scene(2, 9)
    kpm = torch.ones(2, 9, dtype=torch.bool)
    kpm[1, 6:] = False
    for causal in (False, True):
        torch.testing.assert_close(
            knn(x, x, pose, pose, key_padding_mask=kpm, causal=causal),
            full(x, x, pose, pose, key_padding_mask=kpm, causal=causal),
        )


def test_knn_equals_full_restricted_to_the_nearest_keys():
    knn, full = pair(3)
    x, pose = scene(2, 10)
    kpm = torch.ones(2, 10, dtype=torch.bool)
    kpm[0, :4] = False
    dist = torch.cdist(pose[..., :2], pose[..., :2])  # [B, N, N]
    dist = dist.masked_fill(~kpm[:, None], math.inf)  # [B, N, N]
    order = dist.argsort(-1)[..., :3]  # [B, N, 3]
    neighbours = torch.zeros(2, 10, 10, dtype=torch.bool).scatter_(-1, order, True) & kpm[:, None]
    torch.testing.assert_close(
        knn(x, x, pose, pose, key_padding_mask=kpm),
        full(x, x, pose, pose, attn_mask=neighbours),
    )
    assert knn.memory == "O(N·K)" and full.memory == "O(N²)"


def test_nearest_keys_blocks_match_one_shot(monkeypatch):
    g = torch.Generator().manual_seed(2)
    xy_q, xy_k = torch.rand(2, 37, 2, generator=g), torch.rand(2, 23, 2, generator=g)
    allowed = torch.rand(2, 37, 23, generator=g) > 0.5
    one_shot = nearest_keys(xy_q, xy_k, allowed, 5)
    monkeypatch.setattr(rpe_module, "_KNN_BLOCK", 23 * 4)  # blocks of 4 queries
    blocked = nearest_keys(xy_q, xy_k, allowed, 5)
    torch.testing.assert_close(one_shot[0], blocked[0])
    torch.testing.assert_close(one_shot[1], blocked[1])
    assert torch.equal(one_shot[1], torch.gather(allowed, -1, one_shot[0]))


def test_relative_pose_in_query_frame():
    pose_q = torch.tensor([1.0, 1.0, math.pi / 2], dtype=torch.float64)
    pose_k = torch.tensor([1.0, 3.0, math.pi], dtype=torch.float64)
    # The key lies 2 m straight ahead of a query facing +y; its heading is +90 degrees relative.
    expected = torch.tensor([2.0, 0.0, math.pi / 2], dtype=torch.float64)
    torch.testing.assert_close(relative_pose(pose_q, pose_k), expected)
    same = relative_pose(pose_q, pose_q.clone())
    torch.testing.assert_close(same, torch.zeros(3, dtype=torch.float64))


def test_wrap_angle_range():
    angles = torch.linspace(-20, 20, 101, dtype=torch.float64)
    wrapped = wrap_angle(angles)
    assert (wrapped >= -math.pi).all() and (wrapped < math.pi).all()
    torch.testing.assert_close(torch.cos(wrapped), torch.cos(angles))


def test_rejects_bad_neighbour_count():
    with pytest.raises(ValueError, match="k_neighbours"):
        RPEAttention(dim=32, num_heads=4, k_neighbours=0)
