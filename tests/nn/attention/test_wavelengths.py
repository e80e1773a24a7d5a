"""The RoPE spectrum of every rotary variant: which wavelengths each head turns by, per axis.

``pytest -s tests/nn/test_wavelengths.py`` prints the table. The pinned claim (issue 14, item 1):
intra-head and head-by-head hold the same wavelengths per axis, each in as many rotation pairs, so
a Table-2 gap between them is about where the pairs sit (inside a head or in their own heads), not
about one of them seeing the 5-50 m of interactions more finely.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from drope_traj.core.paths import CONF_DIR
from drope_traj.nn.attention.rotary_attention import RotaryAttention

VARIANTS = sorted(
    path.stem for path in (Path(CONF_DIR) / "model" / "net" / "attention").glob("*.yaml")
)


def build(name: str, dim: int, num_heads: int) -> torch.nn.Module:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name=None, overrides=[f"+model/net/attention={name}"])
    return instantiate(cfg.model.net.attention)(dim=dim, num_heads=num_heads)


def wavelengths(module: RotaryAttention) -> dict[str, list[list[float]]]:
    """Per axis, per head: the RoPE wavelengths (metres, ``2 pi / frequency``) of its pairs."""
    weights = module.angle_weights()  # [G, P, 3]
    out: dict[str, list[list[float]]] = {"x": [], "y": []}
    for head in range(module.num_heads):
        table = weights[head % weights.shape[0]]  # [P, 3]
        for axis, column in (("x", 0), ("y", 1)):
            freqs = table[:, column][table[:, column] != 0]
            out[axis].append(sorted(round(2 * math.pi / float(f), 3) for f in freqs))
    return out


def slots(module: RotaryAttention, axis: str) -> Counter:
    """How many pairs of the whole layer turn with ``axis`` at each wavelength."""
    return Counter(w for head in wavelengths(module)[axis] for w in head)


@pytest.mark.parametrize(("dim", "num_heads"), [(64, 4), (128, 8), (32, 4), (128, 4)])
def test_intra_head_and_head_by_head_cover_the_same_wavelengths(dim, num_heads):
    intra, hbh = build("intra_head", dim, num_heads), build("head_by_head", dim, num_heads)
    print(f"\ndim {dim}, {num_heads} heads (head width {dim // num_heads}): wavelengths in m")
    for name in VARIANTS:
        module = build(name, dim, num_heads)
        if not isinstance(module, RotaryAttention):
            continue
        for axis, heads in wavelengths(module).items():
            print(
                f"  {name:16s} {axis}: "
                + " | ".join(" ".join(f"{w:g}" for w in h) or "-" for h in heads)
            )
    for axis in ("x", "y"):
        assert slots(intra, axis) == slots(hbh, axis), axis
        covered = sorted(slots(intra, axis))
        assert covered[0] == pytest.approx(1.0) and covered[-1] == pytest.approx(1000.0)
    assert heading_pairs(intra) == heading_pairs(hbh)
    # Each intra-head head with more than one rung spans short to long (interleaved rungs).
    for head in wavelengths(intra)["x"]:
        assert len(head) == 1 or head[-1] / head[0] >= 100.0


def heading_pairs(module: RotaryAttention) -> int:
    """Pairs of the whole layer that turn with the heading."""
    weights = module.angle_weights()  # [G, P, 3]
    return sum(
        int((weights[h % weights.shape[0], :, 2] != 0).sum()) for h in range(module.num_heads)
    )


def test_default_spectrum_is_the_decades():
    """The paper's width (64, 4 heads of 16): every decade of 1 m - 1 km, in both variants."""
    intra = build("intra_head", 64, 4)
    assert wavelengths(intra)["x"] == [[1.0, 100.0], [10.0, 1000.0], [1.0, 100.0], [10.0, 1000.0]]
    decades = {1.0: 2, 10.0: 2, 100.0: 2, 1000.0: 2}  # each in two pairs per axis
    for name in ("intra_head", "head_by_head"):
        assert slots(build(name, 64, 4), "x") == slots(build(name, 64, 4), "y") == decades
