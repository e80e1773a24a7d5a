"""The shard schema is checked on read: bad members, manifests and old formats fail, naming what
is wrong."""

from __future__ import annotations

import io
import json
import shutil
import tarfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from drope_traj.data.dataset import SceneStream
from drope_traj.data.scene import build_scene, log_payload, scenario_from_log
from drope_traj.data.schema import LOG_MEMBERS, MODEL_MEMBERS, SCHEMA, check_scene
from drope_traj.data.shards import (
    SUMS,
    ShardError,
    _crc,
    iter_samples,
    read_manifest,
    read_shard,
    write_shard,
)
from drope_traj.metrics.scene import eval_agent_indices, sim_agent_indices
from tests.factories import make_scenario, small_config, small_space


def _copy(shard_dir: Path, tmp_path: Path) -> tuple[Path, Path]:
    root = tmp_path / "copy"
    shutil.copytree(shard_dir, root)
    return root, root / read_manifest(str(root))["shards"][0]["name"]


def _edit_member(
    shard: Path, scene: int, member: str, fn: Callable[[np.ndarray], np.ndarray]
) -> None:
    """Rewrite ``shard`` with ``member`` of scene ``scene`` replaced by ``fn(old)`` (raw tar, no
    checks)."""
    samples = list(iter_samples(str(shard)))
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for i, sample in enumerate(samples):
            edited: dict[str, bytes] = {}
            for suffix, data in sample.items():
                if suffix == "__key__":
                    continue
                if suffix == SUMS:  # re-signed: the schema checks, not the checksums, must speak
                    data = json.dumps({k: _crc(v) for k, v in edited.items()}).encode()
                if i == scene and suffix == f"{member}.npy":
                    out = io.BytesIO()
                    np.save(out, fn(np.load(io.BytesIO(data))), allow_pickle=False)
                    data = out.getvalue()
                elif i == scene and suffix == "log.npz" and member.startswith("log_"):
                    with np.load(io.BytesIO(data)) as npz:
                        arrays = {k: npz[k] for k in npz.files}
                    arrays[member] = fn(arrays[member])
                    out = io.BytesIO()
                    np.savez(out, **arrays)
                    data = out.getvalue()
                edited[suffix] = data
                info = tarfile.TarInfo(f"{sample['__key__']}.{suffix}")
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
    shard.write_bytes(buf.getvalue())


def _read_all(root: Path, **kw) -> None:
    for _ in SceneStream(str(root), batch_size=2, **kw):
        pass


@pytest.mark.parametrize(
    ("member", "fn", "found"),
    [
        ("agent_pos", lambda a: np.full_like(a, np.nan), "non-finite"),
        ("agent_pos", lambda a: a.astype(np.float64), "float64"),
        ("agent_pos", lambda a: a[..., :1], "axis 2"),
        ("action", lambda a: a.astype(np.float32), "float32"),
        ("map_points", lambda a: np.concatenate([a, a[:1]]), "map_points"),
        ("log_x", lambda a: np.full_like(a, np.inf), "where log_valid"),
        ("log_map_point_offsets", lambda a: a[::-1].copy(), "CSR offsets"),
        ("sdc_index", lambda a: np.array(999, np.int64), "indices in"),
        ("agent_type", lambda a: np.full_like(a, 9), "codes in [0, 5)"),
        ("map_light", lambda a: np.full_like(a, 12), "codes in [0, 9)"),
        ("action", lambda a: np.full_like(a, -2), "codes in"),
    ],
)
def test_bad_member_names_shard_scene_and_member(
    shard_dir: Path, tmp_path: Path, member: str, fn, found: str
) -> None:
    root, shard = _copy(shard_dir, tmp_path)
    _edit_member(shard, 1, member, fn)
    for read in (lambda: list(read_shard(str(shard))), lambda: _read_all(root)):
        with pytest.raises(ShardError) as err:
            read()
        msg = str(err.value)
        assert shard.name in msg and "'000001'" in msg and repr(member) in msg and found in msg, msg


def test_action_labels_must_lie_in_the_manifests_vocabulary(
    shard_dir: Path, tmp_path: Path
) -> None:
    """An action index past the vocabulary of the shards' action space is named before training
    (cross-entropy would otherwise fail deep inside torch, or a smaller vocabulary pass
    silently)."""
    root, shard = _copy(shard_dir, tmp_path)
    _edit_member(shard, 1, "action", lambda a: np.full_like(a, 30_000))
    with pytest.raises(ShardError, match=r"'action'.*codes in \[-1, \d+\) \(V\)"):
        _read_all(root)


def test_points_per_token_must_match_the_manifest(shard_dir: Path, tmp_path: Path) -> None:
    """A scene consistent in itself but with another P would break collation: caught against the
    manifest."""
    root, shard = _copy(shard_dir, tmp_path)
    _edit_member(shard, 0, "map_points", lambda a: np.concatenate([a, a[:, :1]], axis=1))
    list(read_shard(str(shard)))  # alone, P is free
    with pytest.raises(ShardError, match=r"map_points.*P = 5"):
        _read_all(root)


def test_training_skips_the_log_payload_but_still_checks_it_is_there(
    shard_dir: Path, tmp_path: Path
) -> None:
    batch = next(iter(SceneStream(str(shard_dir), batch_size=2, groups=("model",))))
    assert batch.scenarios is None
    full = next(iter(SceneStream(str(shard_dir), batch_size=2)))
    assert [s.scenario_id for s in full.scenarios] == full.scenario_id
    # NaN in the undecoded payload is not looked at in training, but a missing member is
    root, shard = _copy(shard_dir, tmp_path)
    _edit_member(shard, 0, "log_x", lambda a: np.full_like(a, np.nan))
    _read_all(root, groups=("model",))
    with pytest.raises(ShardError, match="log_x"):
        _read_all(root)


def test_manifest_names_must_be_plain_files_and_counts_exact(
    shard_dir: Path, tmp_path: Path
) -> None:
    root, shard = _copy(shard_dir, tmp_path)
    path = root / "manifest.json"
    good = json.loads(path.read_text())
    for name in ("../../elsewhere/x.tar", "/etc/x.tar", "sub/x.tar", "..", ""):
        bad = json.loads(json.dumps(good))
        bad["shards"][0]["name"] = name
        path.write_text(json.dumps(bad))
        with pytest.raises(ShardError, match="plain file name"):
            SceneStream(str(root), batch_size=2)
    fewer = json.loads(json.dumps(good))  # the manifest lists fewer scenes than the shard holds
    fewer["shards"][0]["scenes"] -= 1
    fewer["num_scenes"] -= 1
    path.write_text(json.dumps(fewer))
    with pytest.raises(
        ShardError, match=rf"{shard.name}: manifest lists 2 scenes, the file holds 3"
    ):
        _read_all(root)
    fewer["num_scenes"] += 1  # totals that disagree with the list
    path.write_text(json.dumps(fewer))
    with pytest.raises(ShardError, match="shard list holds"):
        SceneStream(str(root), batch_size=2)


def test_old_format_says_how_to_rewrite(shard_dir: Path, tmp_path: Path) -> None:
    root, shard = _copy(shard_dir, tmp_path)
    path = root / "manifest.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "format_version": 1}))
    with pytest.raises(ShardError, match=r"format_version 1.*drope-preprocess.*overwrite=true"):
        SceneStream(str(root), batch_size=2)
    # a version-1 shard read on its own: no log payload
    scenes = list(read_shard(str(shard)))
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for i, scene in enumerate(scenes):
            for name in MODEL_MEMBERS:
                out = io.BytesIO()
                np.save(out, scene[name])
                info = tarfile.TarInfo(f"{i:06d}.{name}.npy")
                info.size = len(out.getvalue())
                tar.addfile(info, io.BytesIO(out.getvalue()))
    shard.write_bytes(buf.getvalue())
    with pytest.raises(ShardError, match=r"lacks member 'log.npz'.*overwrite=true"):
        list(read_shard(str(shard)))


def test_writer_refuses_a_scene_that_breaks_the_schema(tmp_path: Path) -> None:
    scene = build_scene(make_scenario(0), small_space(), small_config(), "f", 0)
    check_scene(scene)
    with pytest.raises(ValueError, match="agent_heading"):
        write_shard(tmp_path / "x.tar", [{**scene, "agent_heading": scene["agent_heading"][:, :3]}])
    assert not (tmp_path / "x.tar").exists()


def test_log_payload_round_trips_what_the_metrics_read() -> None:
    sc = make_scenario(3)
    sc.valid[5, 10] = False  # an object not simulated and not scored is dropped from the payload
    payload = log_payload(sc)
    assert set(payload) == set(LOG_MEMBERS) and set(LOG_MEMBERS) | set(MODEL_MEMBERS) == set(SCHEMA)
    back = scenario_from_log({**payload, "scenario_id": np.array(sc.scenario_id)})
    sim, back_sim = sim_agent_indices(sc), sim_agent_indices(back)
    np.testing.assert_array_equal(sc.object_id[sim], back.object_id[back_sim])
    np.testing.assert_array_equal(
        sc.object_id[eval_agent_indices(sc)], back.object_id[eval_agent_indices(back)]
    )
    assert back.object_id[back.sdc_index] == sc.object_id[sc.sdc_index]
    for name in ("x", "y", "z", "heading", "length", "width", "height"):
        np.testing.assert_array_equal(
            getattr(sc, name)[sim].astype(np.float32), getattr(back, name)[back_sim]
        )
    np.testing.assert_array_equal(sc.map_points.astype(np.float32), back.map_points)
    np.testing.assert_array_equal(sc.map_point_offsets, back.map_point_offsets)
    np.testing.assert_array_equal(sc.signal_state, back.signal_state)
    np.testing.assert_array_equal(sc.signal_stop_point.astype(np.float32), back.signal_stop_point)


def test_preprocess_skips_a_scenario_with_a_non_finite_valid_position(tmp_path: Path) -> None:
    from drope_traj.data.writing import preprocess
    from tests.factories import write_tfrecord

    bad = make_scenario(1, scenario_id="nan")
    bad.x[2, 10] = np.nan  # object 2 is valid at the current step
    (tmp_path / "raw").mkdir()
    path = write_tfrecord(
        tmp_path / "raw" / "in.tfrecord", [make_scenario(0, scenario_id="good"), bad]
    )
    manifest = preprocess(str(path), tmp_path / "out", small_space(), small_config())
    assert manifest["num_scenes"] == 1 and manifest["num_skipped"] == 1
    assert (
        "SchemaError" in manifest["skipped"][0]["reason"]
        and "agent_pos" in manifest["skipped"][0]["reason"]
    )


def test_a_packed_payload_that_would_inflate_too_far_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import io
    import zipfile

    from drope_traj.data import shards

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("log_x.npy", b"\0" * 4096)  # compresses to a few bytes
    monkeypatch.setattr(shards, "MAX_PACKED_BYTES", 1024)
    with pytest.raises(ShardError, match="would inflate to 4096 bytes"):
        shards._load_packed(buf.getvalue(), ("log_x",), "s.tar", "000001", "log.npz")
