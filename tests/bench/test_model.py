"""``drope-bench model``: byte and FLOP accounting is exact, fake tensors agree with real ones."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import pytest
import torch
from torch.distributed._tools.mem_tracker import MemTracker

from drope_traj.bench import model as bench
from drope_traj.bench.common import LiveBytes


@pytest.mark.parametrize("variant", ["head_by_head", "scene_centric"])
def test_fake_tensors_give_the_real_bytes_and_flops(variant: str) -> None:
    fake = bench.measure_case(variant, width=16, agents=4, map_tokens=8, sweep="width", fake=True)
    real = bench.measure_case(variant, width=16, agents=4, map_tokens=8, sweep="width", fake=False)
    assert fake.fake and not real.fake
    for key in (
        "parameters",
        "eval_peak_bytes",
        "eval_flops",
        "train_peak_bytes",
        "train_saved_bytes",
        "train_flops",
        "train_forward_flops",
    ):
        assert getattr(fake, key) == getattr(real, key) > 0, key
    assert real.train_flops > real.eval_flops  # backward adds about twice the forward


@pytest.mark.parametrize("variant", ["rpe", "rpe_full"])
def test_rpe_runs_on_real_tensors_since_its_edge_count_depends_on_the_data(variant: str) -> None:
    row = bench.measure_case(variant, width=16, agents=4, map_tokens=8, sweep="width", fake=True)
    assert not row.fake and row.train_flops > row.eval_flops > 0 and row.train_peak_bytes > 0


def test_live_bytes_matches_torch_mem_tracker_on_a_forward_pass() -> None:
    """MemTracker's peak includes the parameters and buffers; LiveBytes leaves them out."""
    net = bench.build_network(bench.network_config("intra_head", 32)).eval()
    agents, map_inputs = bench.scene_inputs(4, 8, net.num_actions)
    net(agents, map_inputs)  # warm-up: lazily built buffers are not part of the pass
    live, tracker = LiveBytes(), MemTracker()
    with tracker, torch.no_grad():
        with live:
            net(agents, map_inputs)
    peak = tracker.get_tracker_snapshot("peak")[torch.device("cpu")]
    static = sum(v for k, v in peak.items() if k != "Total" and k.value in ("Parameter", "Buffer"))
    # equal up to a few small scalars MemTracker attributes differently (measured: 0.4 %)
    assert live.peak == pytest.approx(peak["Total"] - static, rel=0.01)


@pytest.mark.slow
def test_rpe_costs_more_than_drope_and_full_rpe_grows_fastest_with_agents(tmp_path: Path) -> None:
    args = argparse.Namespace(
        variants=["scene_centric", "head_by_head", "rpe_full"],
        widths=[16, 32],
        agents=[4, 8],
        map_tokens=[16],
        fixed_width=16,
        base_agents=None,
        base_map_tokens=None,
        quick=True,
        real=False,
        no_plot=False,
        out=tmp_path,
        name="eff",
    )
    assert bench.run(args) == 0
    with (tmp_path / "eff.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * (2 + 2 + 1)
    assert (tmp_path / "eff.png").stat().st_size > 10_000 and (tmp_path / "eff.json").is_file()
    by = {
        (r["sweep"], r["variant"], int(r["width"]), int(r["agents"]), int(r["map_tokens"])): r
        for r in rows
    }
    big = ("width", 32, 8, 16)
    flops = {v: int(by[(big[0], v, *big[1:])]["eval_flops"]) for v in args.variants}
    assert flops["rpe_full"] > 2 * flops["head_by_head"]
    # head-by-head rotates q/k (elementwise, 0 FLOPs): its matmuls equal scene-centric's up to the
    # pose features
    assert flops["head_by_head"] <= flops["scene_centric"]
    growth = {
        v: int(by[("agents", v, 16, 8, 16)]["train_peak_bytes"])
        / int(by[("agents", v, 16, 4, 16)]["train_peak_bytes"])
        for v in args.variants
    }
    assert growth["rpe_full"] > growth["head_by_head"]
