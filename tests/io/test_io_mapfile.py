from dataclasses import fields

import numpy as np
import pytest
import torch

from gs4.errors import CheckpointError, GS4Error
from gs4.gaussians import GaussianMap, Gaussians
from gs4.io import decode_trajectory, encode_trajectory, load_map, save_map


def random_gaussians(n=40, c=20, f=16, seed=0) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    return Gaussians(
        means=torch.randn(n, 3, generator=g),
        log_scales=torch.randn(n, 3, generator=g),
        quats=torch.randn(n, 4, generator=g),
        opacity_logits=torch.randn(n, generator=g),
        colors=torch.rand(n, 3, generator=g),
        sem_logits=torch.randn(n, c, generator=g),
        features=torch.randn(n, f, generator=g),
        refine_count=torch.randint(0, 9, (n,), generator=g),
        frame_id=torch.randint(0, 100, (n,), generator=g),
        measured=torch.rand(n, generator=g) < 0.7,
    )


def _meta():
    rng = np.random.default_rng(0)
    traj = {i: np.vstack([rng.normal(size=(3, 4)), [0, 0, 0, 1]]) for i in (0, 3, 10)}
    return {
        "frame_index": 10,
        "class_names": ["wall", "floor", "shower curtain"],
        "config": {"tracker": {"kind": "gt"}, "stage": 2, "lr": 1e-3, "refine": True, "note": None},
        "trajectory": encode_trajectory(traj),
    }, traj


def test_round_trip_is_exact(tmp_path):
    g = random_gaussians()
    meta, traj = _meta()
    path = tmp_path / "run.map"
    save_map(path, g, meta)
    back, meta_back = load_map(path)
    for f in fields(Gaussians):
        a, b = getattr(g, f.name), getattr(back, f.name)
        assert a.dtype == b.dtype and torch.equal(a, b), f.name
    assert meta_back == meta
    traj_back = decode_trajectory(meta_back["trajectory"])
    assert sorted(traj_back) == [0, 3, 10]
    for i in traj:
        np.testing.assert_array_equal(traj_back[i], traj[i])


def test_a_file_without_the_measured_field_loads_as_all_measured(tmp_path):
    g = random_gaussians()
    save_map(tmp_path / "m.map", g, {})
    payload = torch.load(tmp_path / "m.map", weights_only=True)
    del payload["tensors"]["measured"]  # as written before the field existed
    torch.save(payload, tmp_path / "old.map")
    back, _ = load_map(tmp_path / "old.map")
    assert back.measured.dtype == torch.bool and bool(back.measured.all()) and torch.equal(back.means, g.means)
    payload["tensors"]["measured"] = torch.ones(len(g), dtype=torch.int64)
    torch.save(payload, tmp_path / "bad.map")
    with pytest.raises(CheckpointError, match="bad.map: field measured is torch.int64; expected a bool tensor"):
        load_map(tmp_path / "bad.map")


def test_saves_a_growing_map_and_checks_dimensions(tmp_path):
    m = GaussianMap(num_classes=20, feature_dim=16, capacity=8)
    m.append(random_gaussians(n=5))
    m.append(random_gaussians(n=7, seed=1))
    save_map(tmp_path / "m.map", m, {})
    back, _ = load_map(tmp_path / "m.map", num_classes=20, feature_dim=16)
    assert len(back) == 12 and torch.equal(back.features, m.view().features)
    with pytest.raises(CheckpointError, match="m.map.*21"):
        load_map(tmp_path / "m.map", num_classes=21)
    with pytest.raises(CheckpointError, match="feature dimension 16; expected 64"):
        load_map(tmp_path / "m.map", feature_dim=64)


def test_missing_corrupt_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match="nothing.map"):
        load_map(tmp_path / "nothing.map")
    (tmp_path / "junk.map").write_bytes(b"not a torch file at all")
    with pytest.raises(CheckpointError, match="junk.map"):
        load_map(tmp_path / "junk.map")
    save_map(tmp_path / "good.map", random_gaussians(), {"a": 1})
    data = (tmp_path / "good.map").read_bytes()
    (tmp_path / "cut.map").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="cut.map"):
        load_map(tmp_path / "cut.map")
    torch.save({"state_dict": {}}, tmp_path / "ckpt.pt")
    with pytest.raises(CheckpointError, match="ckpt.pt.*format"):
        load_map(tmp_path / "ckpt.pt")
    payload = torch.load(tmp_path / "good.map", weights_only=True)
    payload["tensors"]["colors"] = payload["tensors"]["colors"][:3]
    torch.save(payload, tmp_path / "mismatch.map")
    with pytest.raises(CheckpointError, match="mismatch.map.*colors"):
        load_map(tmp_path / "mismatch.map")
    del payload["tensors"]["features"]
    torch.save(payload, tmp_path / "nofeat.map")
    with pytest.raises(CheckpointError, match="features"):
        load_map(tmp_path / "nofeat.map")


def test_meta_that_json_cannot_hold_is_refused_and_old_file_kept(tmp_path):
    path = tmp_path / "run.map"
    save_map(path, random_gaussians(), {"frame_index": 1})
    before = path.read_bytes()
    with pytest.raises(GS4Error, match=r"meta\['trajectory'\] has the key 3 of type int; JSON keys must be str"):
        save_map(path, random_gaussians(seed=2), {"trajectory": {3: [1.0]}})
    with pytest.raises(GS4Error, match=r"meta\['K'\] is a ndarray"):
        save_map(path, random_gaussians(seed=2), {"K": np.eye(3)})
    with pytest.raises(GS4Error, match="finite"):
        save_map(path, random_gaussians(seed=2), {"x": float("nan")})
    with pytest.raises(GS4Error, match="missing_dir"):
        save_map(tmp_path / "missing_dir" / "run.map", random_gaussians(), {})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.map"]


def test_trajectory_codec_rejects_bad_poses():
    with pytest.raises(GS4Error, match="frame 2"):
        encode_trajectory({2: np.eye(3)})
    with pytest.raises(CheckpointError):
        decode_trajectory({"indices": [0, 1], "T_world_camera": [[0.0] * 16]})
