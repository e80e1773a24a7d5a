"""The contract every attention YAML in ``conf/model/net/attention`` must honour.

Each config is composed through Hydra (as the training app does), instantiated as a partial and
built with the structural arguments. The checks: shapes for self- and cross-attention, no
influence of padded keys, finite outputs and gradients even for queries without any key, causal
masking and its KV-cache alignment (queries = last Nq positions), the declared invariances (and
their failure where a variant does not declare them), and the fused path against a float64
explicit-softmax reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from drope_traj.core.paths import CONF_DIR
from drope_traj.nn.attention import PoseAttention

ATTENTION_DIR = CONF_DIR / "model" / "net" / "attention"
VARIANTS = sorted(path.stem for path in Path(ATTENTION_DIR).glob("*.yaml"))
DIM, HEADS = 32, 4


def build(name: str, dtype: torch.dtype = torch.float32, seed: int = 0) -> PoseAttention:
    """Compose ``model/net/attention=<name>`` and instantiate it with ``dim``/``num_heads``."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name=None, overrides=[f"+model/net/attention={name}"])
    torch.manual_seed(seed)
    module = instantiate(cfg.model.net.attention)(dim=DIM, num_heads=HEADS)
    return module.to(dtype).eval()


def poses(b: int, n: int, dtype: torch.dtype, generator: torch.Generator) -> torch.Tensor:
    """Random poses in a 40 m square with headings anywhere in (-pi, pi)."""
    xy = torch.rand(b, n, 2, generator=generator, dtype=dtype) * 40.0 - 20.0
    heading = (torch.rand(b, n, 1, generator=generator, dtype=dtype) * 2.0 - 1.0) * math.pi
    return torch.cat((xy, heading), dim=-1)  # [B, N, 3]


def inputs(b: int, nq: int, nk: int, dtype: torch.dtype = torch.float32, seed: int = 1):
    """Random tokens and poses for a cross-attention call."""
    g = torch.Generator().manual_seed(seed)
    x_q = torch.randn(b, nq, DIM, generator=g, dtype=dtype)
    x_kv = torch.randn(b, nk, DIM, generator=g, dtype=dtype)
    return x_q, x_kv, poses(b, nq, dtype, g), poses(b, nk, dtype, g)


def test_every_variant_is_listed():
    expected = {"plain", "scene_centric", "rpe", "rope_only", "head_by_head", "intra_head"}
    assert expected <= set(VARIANTS)


@pytest.mark.parametrize("name", VARIANTS)
def test_declares_claims(name):
    module = build(name)
    assert isinstance(module, PoseAttention)
    assert isinstance(module.translation_invariant, bool)
    assert isinstance(module.heading_periodic, bool)
    assert module.memory in {"O(N)", "O(N·K)", "O(N²)"}


@pytest.mark.parametrize("name", VARIANTS)
def test_shapes_self_and_cross(name):
    module = build(name)
    x_q, x_kv, p_q, p_kv = inputs(2, 5, 9)
    assert module(x_q, x_kv, p_q, p_kv).shape == (2, 5, DIM)
    assert module(x_kv, x_kv, p_kv, p_kv).shape == (2, 9, DIM)
    kpm = torch.ones(2, 9, dtype=torch.bool)
    assert module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm).shape == (2, 5, DIM)


@pytest.mark.parametrize("name", VARIANTS)
def test_projected_key_values_reproduce_the_tokens(name):
    """``project_kv`` once + reuse (the rollout's map cache) == passing the key tokens."""
    module = build(name)
    x_q, x_kv, p_q, p_kv = inputs(2, 5, 9)
    kpm = torch.ones(2, 9, dtype=torch.bool)
    kpm[1, 6:] = False
    direct = module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm)
    kv = module.project_kv(x_kv, p_kv)
    assert kv.k.shape == kv.v.shape == (2, HEADS, 9, DIM // HEADS)
    cached = module(x_q, kv, p_q, key_padding_mask=kpm)
    torch.testing.assert_close(cached, direct, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="pose_kv"):
        module(x_q, x_kv, p_q)


@pytest.mark.parametrize("name", VARIANTS)
def test_padded_keys_have_no_influence(name):
    module = build(name)
    x_q, x_kv, p_q, p_kv = inputs(2, 6, 10)
    kpm = torch.ones(2, 10, dtype=torch.bool)
    kpm[0, 7:] = False
    kpm[1, ::3] = False
    out = module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm)
    g = torch.Generator().manual_seed(7)
    x_kv2, p_kv2 = x_kv.clone(), p_kv.clone()
    x_kv2[~kpm] = torch.randn(int((~kpm).sum()), DIM, generator=g) * 10.0
    # Move padded keys right next to the queries: kNN must still ignore them.
    p_kv2[~kpm] = p_q[:, :1].expand(-1, 10, -1)[~kpm] + 0.01
    out2 = module(x_q, x_kv2, p_q, p_kv2, key_padding_mask=kpm)
    torch.testing.assert_close(out, out2)


@pytest.mark.parametrize("name", VARIANTS)
def test_queries_without_keys_are_finite_and_differentiable(name):
    module = build(name).train()
    x_q, x_kv, p_q, p_kv = inputs(2, 4, 6)
    x_q.requires_grad_(True)
    x_kv.requires_grad_(True)
    kpm = torch.ones(2, 6, dtype=torch.bool)
    kpm[1] = False  # scene 1: every key padded
    out = module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm)
    assert torch.isfinite(out).all()
    # With no key the attention result is zero, so every query returns the output bias.
    torch.testing.assert_close(out[1], module.out_proj.bias.expand(4, DIM))
    out.square().sum().backward()
    grads = [x_q.grad, x_kv.grad] + [p.grad for p in module.parameters() if p.grad is not None]
    assert all(torch.isfinite(g).all() for g in grads)
    assert x_kv.grad[1].abs().max() == 0.0  # padded keys get no gradient


@pytest.mark.parametrize("name", VARIANTS)
def test_query_mask_zeroes_padded_queries_only(name):
    """``query_mask``: real queries' outputs are unchanged, padded ones are zero before the output
    projection (a variant may skip their work)."""
    module = build(name, torch.float64)
    x_q, x_kv, p_q, p_kv = inputs(2, 6, 9, torch.float64)
    kpm = torch.ones(2, 9, dtype=torch.bool)
    kpm[1, 5:] = False
    query_mask = torch.ones(2, 6, dtype=torch.bool)
    query_mask[0, 4:] = False
    query_mask[1, ::2] = False
    out = module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm)
    masked = module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm, query_mask=query_mask)
    torch.testing.assert_close(masked[query_mask], out[query_mask])
    bias = module.out_proj.bias.expand(int((~query_mask).sum()), DIM)
    torch.testing.assert_close(masked[~query_mask], bias)
    relation = module.encode_relation(p_q, p_kv, key_padding_mask=kpm, query_mask=query_mask)
    shared = module(x_q, x_kv, p_q, p_kv, kpm, relation=relation, query_mask=query_mask)
    torch.testing.assert_close(shared, masked)


@pytest.mark.parametrize("name", VARIANTS)
def test_gradients_finite(name):
    module = build(name).train()
    x_q, x_kv, p_q, p_kv = inputs(2, 7, 7)
    p_kv = p_q.clone()
    p_kv[:, 3] = p_kv[:, 2]  # two tokens at the same pose: RPE's atan2 / sqrt at zero
    x_q.requires_grad_(True)
    out = module(x_q, x_kv, p_q, p_kv)
    out.sum().backward()
    assert torch.isfinite(x_q.grad).all()
    for param in module.parameters():
        assert param.grad is None or torch.isfinite(param.grad).all()


@pytest.mark.parametrize("name", VARIANTS)
def test_causal_masks_future_and_kv_cache_alignment(name):
    module = build(name, torch.float64)
    _, x, _, p = inputs(3, 1, 8, torch.float64)
    kpm = torch.ones(3, 8, dtype=torch.bool)
    kpm[1, :3] = False  # an agent that appears at step 3: its first queries see no key
    full = module(x, x, p, p, key_padding_mask=kpm, causal=True)  # [B, 8, C]
    x2, p2 = x.clone(), p.clone()
    x2[:, 5:] += 3.0
    p2[:, 5:, :2] += 5.0
    changed = module(x2, x2, p2, p2, key_padding_mask=kpm, causal=True)
    torch.testing.assert_close(full[:, :5], changed[:, :5])  # the past never sees the future
    # Incremental decoding: the last 3 queries against all 8 keys (a KV cache of 5 + 3 new).
    tail = module(x[:, 5:], x, p[:, 5:], p, key_padding_mask=kpm, causal=True)
    torch.testing.assert_close(tail, full[:, 5:])
    assert torch.isfinite(full).all()


@pytest.mark.parametrize("name", VARIANTS)
def test_attn_mask_matches_key_padding(name):
    module = build(name, torch.float64)
    x_q, x_kv, p_q, p_kv = inputs(2, 5, 7, torch.float64)
    kpm = torch.rand(2, 7, generator=torch.Generator().manual_seed(3)) > 0.4
    by_padding = module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm)
    by_pairs = module(x_q, x_kv, p_q, p_kv, attn_mask=kpm[:, None, :].expand(2, 5, 7))
    torch.testing.assert_close(by_padding, by_pairs)


def shifted(pose: torch.Tensor, offset: tuple[float, float]) -> torch.Tensor:
    out = pose.clone()
    out[..., 0] += offset[0]
    out[..., 1] += offset[1]
    return out


@pytest.mark.parametrize("name", VARIANTS)
def test_translation_invariance_as_declared(name):
    module = build(name, torch.float64)
    x_q, x_kv, p_q, p_kv = inputs(2, 6, 9, torch.float64)
    out = module(x_q, x_kv, p_q, p_kv)
    out_shift = module(x_q, x_kv, shifted(p_q, (137.25, -58.5)), shifted(p_kv, (137.25, -58.5)))
    if module.translation_invariant:
        torch.testing.assert_close(out, out_shift, rtol=1e-7, atol=1e-7)
    else:
        assert (out - out_shift).abs().max() > 1e-3


@pytest.mark.parametrize("name", VARIANTS)
def test_heading_periodicity_as_declared(name):
    module = build(name, torch.float64)
    x_q, x_kv, p_q, p_kv = inputs(2, 6, 9, torch.float64)
    g = torch.Generator().manual_seed(11)
    turns_q = torch.randint(-3, 4, (2, 6), generator=g).double() * 2.0 * math.pi
    turns_kv = torch.randint(-3, 4, (2, 9), generator=g).double() * 2.0 * math.pi
    p_q2, p_kv2 = p_q.clone(), p_kv.clone()
    p_q2[..., 2] += turns_q
    p_kv2[..., 2] += turns_kv
    out = module(x_q, x_kv, p_q, p_kv)
    out_turned = module(x_q, x_kv, p_q2, p_kv2)
    if module.heading_periodic:
        torch.testing.assert_close(out, out_turned, rtol=1e-7, atol=1e-7)
    else:
        assert (out - out_turned).abs().max() > 1e-3


def reference_sdpa(query, key, value, attn_mask=None, dropout_p=0.0, is_causal=False, scale=None):
    """Explicit float64 softmax attention, the slow reference for the fused kernel."""
    assert dropout_p == 0.0 and not is_causal and scale is None
    scores = query.double() @ key.double().transpose(-1, -2) / math.sqrt(query.shape[-1])
    if attn_mask is not None:
        scores = scores.masked_fill(~attn_mask, -math.inf)
    return (torch.softmax(scores, dim=-1) @ value.double()).to(query.dtype)


@pytest.mark.parametrize("name", VARIANTS)
def test_fused_float32_matches_float64_reference(name, monkeypatch):
    x_q, x_kv, p_q, p_kv = inputs(2, 6, 11)
    kpm = torch.ones(2, 11, dtype=torch.bool)
    kpm[0, 8:] = False
    module = build(name)
    fused = module(x_q, x_kv, p_q, p_kv, key_padding_mask=kpm)
    monkeypatch.setattr(F, "scaled_dot_product_attention", reference_sdpa)
    reference = build(name, torch.float64)(
        x_q.double(), x_kv.double(), p_q.double(), p_kv.double(), key_padding_mask=kpm
    )
    torch.testing.assert_close(fused.double(), reference, rtol=1e-4, atol=2e-5)
