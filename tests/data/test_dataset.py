"""Streaming dataset and DataModule: rank/worker split, shuffle, mid-epoch resume, Lightning."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from drope_traj.core.paths import CONF_DIR
from drope_traj.data.batch import SceneBatch
from drope_traj.data.datamodule import EpochLoader, SceneDataModule
from drope_traj.data.dataset import SceneStream, batches_by_size, split_epoch
from drope_traj.data.shards import read_manifest
from drope_traj.kinematics import ActionSpace
from tests.factories import small_space

ALL = {f"f{f}s{i}" for f in range(2) for i in range(12)}


def _ids(loader) -> list[str]:
    return [sid for batch in loader for sid in batch.scenario_id]


def _stream(root: Path, rank: int = 0, world: int = 1, workers: int = 0, **kw) -> SceneStream:
    ds = SceneStream(str(root), **{"batch_size": 2, **kw})
    ds.set_distributed(rank, world, workers)
    return ds


@pytest.mark.parametrize("equalize", [False, True])
def test_split_epoch_is_disjoint_and_complete(equalize: bool) -> None:
    counts = [3, 5, 1, 4, 4, 2, 7]
    order = np.random.default_rng(0).permutation(len(counts))
    slots = split_epoch(counts, order, 4, equalize)
    taken = [(p.shard, i) for slot in slots for p in slot for i in range(p.start, p.stop)]
    assert len(taken) == len(set(taken))
    sizes = [sum(p.stop - p.start for p in slot) for slot in slots]
    if equalize:
        assert sizes == [26 // 4] * 4
    else:
        assert set(taken) == {(s, i) for s, n in enumerate(counts) for i in range(n)}
        assert max(sizes) - min(sizes) <= 1


def test_two_ranks_two_workers_disjoint_and_complete(shard_dir: Path) -> None:
    per_rank = []
    for rank in range(2):
        ds = _stream(shard_dir, rank, 2, 2, shuffle=True, seed=3)
        loader = EpochLoader(ds, num_workers=2)
        ids = _ids(loader)
        assert len(loader) == len(list(loader))  # len() is exact (2 batches per worker here)
        per_rank.append(ids)
    assert not set(per_rank[0]) & set(per_rank[1])
    assert Counter(per_rank[0] + per_rank[1]) == Counter(ALL)  # every scene exactly once


def test_equalized_ranks_yield_equal_batches(shard_dir: Path) -> None:
    counts = [
        len(EpochLoader(_stream(shard_dir, r, 3, 2, shuffle=True, equalize=True), 0))
        for r in range(3)
    ]
    assert len(set(counts)) == 1
    total = sum(
        len(_ids(EpochLoader(_stream(shard_dir, r, 3, 0, shuffle=True, equalize=True), 0)))
        for r in range(3)
    )
    assert total == 24  # 24 // 3 per rank: nothing lost when it divides


def test_shuffle_is_deterministic_per_seed_and_epoch(shard_dir: Path) -> None:
    def order(seed: int, epoch: int) -> list[str]:
        ds = _stream(shard_dir, shuffle=True, seed=seed)
        ds.set_epoch(epoch)
        return _ids(EpochLoader(ds, 0, epoch_fn=lambda: epoch))

    assert order(1, 0) == order(1, 0)
    assert order(1, 0) != order(1, 1) and order(1, 0) != order(2, 0)
    assert sorted(order(1, 1)) == sorted(ALL)
    plain = _ids(EpochLoader(_stream(shard_dir), 0))
    assert plain == _ids(EpochLoader(_stream(shard_dir), 0))  # eval order is fixed


def test_batches_by_size_keeps_the_scenes_and_groups_similar_agent_counts() -> None:
    counts = np.random.default_rng(0).integers(10, 129, size=64)
    scenes = [{"agent_id": np.zeros(n), "name": i} for i, n in enumerate(counts)]
    out = batches_by_size(scenes, 8, np.random.default_rng(1))
    assert sorted(s["name"] for s in out) == list(range(64))
    assert out == batches_by_size(scenes, 8, np.random.default_rng(1))  # deterministic
    runs = [[len(s["agent_id"]) for s in out[i : i + 8]] for i in range(0, 64, 8)]
    assert all(r == sorted(r) for r in runs)  # each batch is one run of the sorted counts
    ordered = sorted(runs)
    assert all(a[-1] <= b[0] for a, b in zip(ordered, ordered[1:], strict=False))  # disjoint
    assert [r[0] for r in runs] != sorted(r[0] for r in runs)  # the batches' order is shuffled
    padded = sum(max(r) for r in runs) * 8
    random_padded = sum(max(counts[i : i + 8]) for i in range(0, 64, 8)) * 8
    assert counts.sum() / padded > 0.9 > counts.sum() / random_padded


@pytest.mark.parametrize(("workers", "size_batches"), [(0, False), (2, False), (2, True)])
def test_mid_epoch_resume_sees_exactly_the_rest(
    shard_dir: Path, workers: int, size_batches: bool
) -> None:
    kw = {"workers": workers, "shuffle": True, "seed": 5, "size_batches": size_batches}
    loader = EpochLoader(_stream(shard_dir, **kw), workers)
    full = _ids(EpochLoader(_stream(shard_dir, **kw), workers))
    it = iter(loader)
    seen = [sid for _ in range(5) for sid in next(it).scenario_id]
    state = loader.state_dict()
    del it, loader
    fresh = EpochLoader(_stream(shard_dir, **kw), workers)
    fresh.load_state_dict(state)
    rest = _ids(fresh)
    assert Counter(seen + rest) == Counter(ALL)
    assert seen + rest == full  # same order as an uninterrupted epoch


def test_collated_batch_shapes(shard_dir: Path) -> None:
    batch = next(iter(EpochLoader(_stream(shard_dir, batch_size=3), 0)))
    assert isinstance(batch, SceneBatch) and batch.batch_size == 3
    b, a = batch.agent_mask.shape
    assert batch.agent_pos.shape == (b, a, 19, 2) and batch.action.dtype == torch.long
    assert (batch.action[~batch.agent_mask] == -1).all() and not batch.agent_valid[
        ~batch.agent_mask
    ].any()
    assert (
        batch.map_points.shape[:2] == batch.map_mask.shape and batch.origin.dtype == torch.float64
    )
    moved = batch.to("cpu")
    assert moved.scenario_id == batch.scenario_id


class _Recorder(L.LightningModule):
    """Counts the scenes it trains on; one weight so the optimizer has something to step."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.seen: list[str] = []

    def training_step(self, batch: SceneBatch, batch_idx: int) -> torch.Tensor:
        assert isinstance(batch, SceneBatch)
        self.seen += batch.scenario_id
        return (self.w * batch.agent_speed.mean()).sum() + self.w.square().sum()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


class _CrashAfter(L.Callback):
    """Saves a checkpoint after ``step`` optimizer steps and stops: a run killed mid-epoch."""

    def __init__(self, step: int, path: Path) -> None:
        self.step, self.path = step, path

    def on_train_batch_end(self, trainer: L.Trainer, *args) -> None:
        if trainer.global_step == self.step:
            trainer.save_checkpoint(self.path)
            trainer.should_stop = True


def _trainer(tmp_path: Path, **kw) -> L.Trainer:
    return L.Trainer(
        default_root_dir=tmp_path,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        limit_val_batches=0,
        num_sanity_val_steps=0,
        accelerator="cpu",
        **kw,
    )


@pytest.mark.slow
def test_lightning_checkpoint_resumes_mid_epoch(shard_dir: Path, tmp_path: Path) -> None:
    def dm() -> SceneDataModule:
        return SceneDataModule(
            str(shard_dir),
            None,
            None,
            small_space(),
            batch_size=2,
            num_workers=2,
            seed=7,
            drop_last=False,
        )

    ckpt = tmp_path / "mid.ckpt"
    first = _Recorder()
    _trainer(tmp_path, max_epochs=1, callbacks=[_CrashAfter(4, ckpt)]).fit(first, datamodule=dm())
    assert len(first.seen) == 8
    saved = torch.load(ckpt, weights_only=True)
    assert saved["loops"]["fit_loop"]["state_dict"]["combined_loader"]  # the loader position
    assert saved["SceneDataModule"]["seed"] == 7  # what it depends on
    second = _Recorder()
    _trainer(tmp_path, max_epochs=1).fit(second, datamodule=dm(), ckpt_path=ckpt, weights_only=True)
    assert Counter(first.seen + second.seen) == Counter(ALL)
    # A checkpoint from other data is refused with a message.
    other = SceneDataModule(
        str(shard_dir), None, None, small_space(), batch_size=2, num_workers=2, seed=8
    )
    with pytest.raises(ValueError, match="seed"):
        _trainer(tmp_path, max_epochs=1).fit(
            _Recorder(), datamodule=other, ckpt_path=ckpt, weights_only=True
        )


def test_workers_start_from_a_forkserver_and_see_the_same_scenes(shard_dir: Path) -> None:
    def ids(**kw) -> list[str]:
        dm = SceneDataModule(str(shard_dir), None, None, small_space(), batch_size=2, seed=5, **kw)
        loader = dm.train_dataloader()
        if kw.get("num_workers"):
            assert loader.multiprocessing_context.get_start_method() == "forkserver"
        return _ids(loader)

    in_process = ids(num_workers=0)
    assert Counter(ids(num_workers=2)) == Counter(in_process)  # same scenes, split over workers
    with pytest.raises(ValueError, match="multiprocessing_context='vfork'"):
        SceneDataModule(str(shard_dir), None, None, small_space(), multiprocessing_context="vfork")


def test_action_space_mismatch_is_refused(shard_dir: Path) -> None:
    other = ActionSpace.from_grid(num_accel=5, num_yaw_rate=5)
    with pytest.raises(ValueError, match="action space"):
        SceneDataModule(str(shard_dir), None, None, other).setup("fit")


def test_val_subset_and_config(shard_dir: Path, tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    (data_dir / "processed").mkdir(parents=True)
    for split in ("train", "val", "test"):
        (data_dir / "processed" / split).symlink_to(shard_dir)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                "data=generated",
                f"paths.data_dir={data_dir}",
                "data.val_subset=5",
                "data.num_workers=0",
                "data.eval_batch_size=2",
                "data.action_space.num_accel=9",
                "data.action_space.num_yaw_rate=9",
            ],
        )
    dm = instantiate(cfg.data)
    assert isinstance(dm, SceneDataModule) and dm.action_space == small_space()
    dm.setup("fit")
    val = _ids(dm.val_dataloader())
    assert val == _ids(dm.val_dataloader()) and len(val) == 5
    assert sorted(_ids(dm.train_dataloader())) == sorted(ALL)  # 3 full batches of 8
    assert read_manifest(str(shard_dir))["num_scenes"] == 24
