import numpy as np
from numpy.lib.recfunctions import repack_fields
import pytest
import torch
from plyfile import PlyData

from gs4.data.classes import SCANNET20_PALETTE
from gs4.errors import DataError, GS4Error
from gs4.gaussians import Gaussians
from gs4.io import PLY_PROPERTIES, SH_C0, read_ply, write_ply
from gs4.io import ply as ply_module


def random_gaussians(n=64, c=20, f=8, seed=0) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    return Gaussians(
        means=torch.randn(n, 3, generator=g),
        log_scales=torch.randn(n, 3, generator=g) - 4,
        quats=torch.randn(n, 4, generator=g) * 3,
        opacity_logits=torch.randn(n, generator=g) * 2,
        colors=torch.rand(n, 3, generator=g),
        sem_logits=torch.randn(n, c, generator=g) * 3,
        features=torch.randn(n, f, generator=g),
        refine_count=torch.randint(0, 9, (n,), generator=g),
        frame_id=torch.randint(0, 100, (n,), generator=g),
    )


def test_layout_seen_by_plyfile(tmp_path):
    g = random_gaussians()
    path = tmp_path / "map.ply"
    write_ply(path, g)
    ply = PlyData.read(str(path))
    assert ply.byte_order == "<" and not ply.text
    assert [e.name for e in ply.elements] == ["vertex"]
    names = [p.name for p in ply["vertex"].properties]
    expected = (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
        + [f"f_rest_{i}" for i in range(45)]
        + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3", "label", "label_conf"]
    )
    assert names == expected == list(PLY_PROPERTIES)
    assert {p.name: p.val_dtype for p in ply["vertex"].properties}["label"] in ("u1", "uint8", "uchar")
    assert b"format binary_little_endian 1.0" in path.read_bytes()[:200]
    v = ply["vertex"].data
    assert len(v) == len(g)
    np.testing.assert_allclose(np.stack([v["f_dc_0"], v["f_dc_1"], v["f_dc_2"]], 1), (g.colors.numpy() - 0.5) / SH_C0, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(v["opacity"], g.opacity_logits.numpy(), rtol=1e-6)
    np.testing.assert_allclose(np.stack([v[f"scale_{i}"] for i in range(3)], 1), g.log_scales.numpy(), rtol=1e-6)
    q = np.stack([v[f"rot_{i}"] for i in range(4)], 1)
    np.testing.assert_allclose(q, (g.quats / g.quats.norm(dim=1, keepdim=True)).numpy(), atol=1e-6)
    assert not any(v[f"f_rest_{i}"].any() for i in range(45)) and not v["nx"].any()
    np.testing.assert_array_equal(v["label"], g.sem_logits.argmax(1).numpy())
    np.testing.assert_allclose(v["label_conf"], torch.softmax(g.sem_logits, 1).max(1).values.numpy(), rtol=1e-6)
    assert "gs4 num_classes 20" in ply.comments


def test_round_trip_loses_only_float_precision(tmp_path):
    g = random_gaussians(n=200)
    path = tmp_path / "map.ply"
    write_ply(path, g)
    back = read_ply(path)
    assert len(back) == len(g) and back.num_classes == 20 and back.feature_dim == 0
    for name in ("means", "log_scales", "opacity_logits", "colors"):
        torch.testing.assert_close(getattr(back, name), getattr(g, name), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(back.quats, g.quats / g.quats.norm(dim=1, keepdim=True), rtol=1e-6, atol=1e-6)
    assert torch.equal(back.sem_logits.argmax(1), g.sem_logits.argmax(1))
    torch.testing.assert_close(torch.softmax(back.sem_logits, 1).max(1).values, torch.softmax(g.sem_logits, 1).max(1).values, rtol=1e-5, atol=1e-5)
    assert (back.frame_id == -1).all() and (back.refine_count == 0).all()
    write_ply(tmp_path / "again.ply", back)  # a read map writes back the same values
    first = PlyData.read(str(path))["vertex"].data
    again = PlyData.read(str(tmp_path / "again.ply"))["vertex"].data
    for name in PLY_PROPERTIES:
        np.testing.assert_allclose(again[name], first[name], rtol=1e-5, atol=1e-5, err_msg=name)
    np.testing.assert_array_equal(again["label"], first["label"])


def test_semantic_ply_uses_the_palette(tmp_path):
    g = random_gaussians()
    write_ply(tmp_path / "map_semantic.ply", g, semantic=True)
    back = read_ply(tmp_path / "map_semantic.ply")
    expected = SCANNET20_PALETTE[g.sem_logits.argmax(1).numpy()] / 255.0
    np.testing.assert_allclose(back.colors.numpy(), expected, atol=1e-6)
    torch.testing.assert_close(back.means, g.means)


def test_gaussians_without_classes_and_empty_maps(tmp_path):
    g = random_gaussians(n=5, c=0)
    write_ply(tmp_path / "a.ply", g)
    v = PlyData.read(str(tmp_path / "a.ply"))["vertex"].data
    assert (v["label"] == 255).all() and (v["label_conf"] == 0).all()
    back = read_ply(tmp_path / "a.ply")
    assert back.sem_logits.shape == (5, 0)
    write_ply(tmp_path / "empty.ply", random_gaussians(n=0))
    assert len(read_ply(tmp_path / "empty.ply")) == 0


def test_reads_a_foreign_3dgs_file_without_labels(tmp_path):
    arr = ply_module.gaussians_to_ply_array(random_gaussians(n=7))
    names = [n for n in arr.dtype.names if n not in ("label", "label_conf")]
    from plyfile import PlyElement

    PlyData([PlyElement.describe(repack_fields(arr[names]), "vertex")]).write(str(tmp_path / "foreign.ply"))
    assert read_ply(tmp_path / "foreign.ply").sem_logits.shape == (7, 0)
    assert read_ply(tmp_path / "foreign.ply", num_classes=20).sem_logits.shape == (7, 20)


def test_unwritable_destination_names_the_path(tmp_path):
    g = random_gaussians(n=3)
    with pytest.raises(GS4Error, match="no_such_folder"):
        write_ply(tmp_path / "no_such_folder" / "map.ply", g)
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(GS4Error, match="a_file"):
        write_ply(tmp_path / "a_file" / "map.ply", g)
    (tmp_path / "dir.ply").mkdir()
    with pytest.raises(GS4Error, match="dir.ply"):
        write_ply(tmp_path / "dir.ply", g)


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "map.ply"
    write_ply(path, random_gaussians(n=10))
    before = path.read_bytes()

    def broken_write(self, stream):
        stream.write(b"ply\nhalf a header")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ply_module.PlyData, "write", broken_write)
    with pytest.raises(GS4Error, match="No space left"):
        write_ply(path, random_gaussians(n=20, seed=1))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.ply"]


def test_bad_files_raise_data_error(tmp_path):
    with pytest.raises(DataError, match="missing.ply"):
        read_ply(tmp_path / "missing.ply")
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01 not a ply")
    with pytest.raises(DataError, match="junk.ply"):
        read_ply(tmp_path / "junk.ply")
    from plyfile import PlyElement

    pts = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    PlyData([PlyElement.describe(pts, "vertex")]).write(str(tmp_path / "points.ply"))
    with pytest.raises(DataError, match="f_dc_0"):
        read_ply(tmp_path / "points.ply")
