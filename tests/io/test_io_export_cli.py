import argparse

import numpy as np
import torch
from plyfile import PlyData

from gs4.cli import main
from gs4.data.classes import SCANNET20_PALETTE
from gs4.gaussians import Gaussians
from gs4.io import SH_C0, save_map
from gs4.io import export_cli


def _gaussians(n=30) -> Gaussians:
    g = torch.Generator().manual_seed(0)
    return Gaussians(
        means=torch.randn(n, 3, generator=g),
        log_scales=torch.randn(n, 3, generator=g) - 3,
        quats=torch.randn(n, 4, generator=g),
        opacity_logits=torch.randn(n, generator=g),
        colors=torch.rand(n, 3, generator=g),
        sem_logits=torch.randn(n, 20, generator=g),
        features=torch.randn(n, 4, generator=g),
        refine_count=torch.zeros(n, dtype=torch.int64),
        frame_id=torch.zeros(n, dtype=torch.int64),
    )


def test_export_writes_both_plys(tmp_path, capsys):
    g = _gaussians()
    save_map(tmp_path / "run.map", g, {"frame_index": 3})
    out = tmp_path / "out" / "nested"
    assert main(["export", "--map", str(tmp_path / "run.map"), "--out", str(out)]) == 0
    assert "map.ply" in capsys.readouterr().out
    rgb = PlyData.read(str(out / "map.ply"))["vertex"].data
    sem = PlyData.read(str(out / "map_semantic.ply"))["vertex"].data
    np.testing.assert_allclose(rgb["x"], g.means[:, 0].numpy())
    np.testing.assert_allclose(rgb["f_dc_1"] * SH_C0 + 0.5, g.colors[:, 1].numpy(), atol=1e-6)
    labels = g.sem_logits.argmax(1).numpy()
    np.testing.assert_array_equal(sem["label"], labels)
    np.testing.assert_allclose(sem["f_dc_0"] * SH_C0 + 0.5, SCANNET20_PALETTE[labels, 0] / 255.0, atol=1e-6)


def test_export_measured_only_leaves_out_the_far_stand_ins(tmp_path, capsys):
    g = _gaussians()
    g.measured = torch.arange(len(g)) % 3 != 0
    save_map(tmp_path / "run.map", g, {})
    assert main(["export", "--map", str(tmp_path / "run.map"), "--out", str(tmp_path / "all")]) == 0
    assert main(["export", "--map", str(tmp_path / "run.map"), "--out", str(tmp_path / "geo"), "--measured-only"]) == 0
    capsys.readouterr()
    assert len(PlyData.read(str(tmp_path / "all" / "map.ply"))["vertex"].data) == len(g)
    for name in ("map.ply", "map_semantic.ply"):
        v = PlyData.read(str(tmp_path / "geo" / name))["vertex"].data
        np.testing.assert_allclose(v["x"], g.means[g.measured, 0].numpy())


def test_export_errors_are_one_line_and_nonzero(tmp_path, capsys):
    assert main(["export", "--map", str(tmp_path / "absent.map"), "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err.strip()
    assert "absent.map" in err and len(err.splitlines()) == 1
    save_map(tmp_path / "run.map", _gaussians(), {})
    (tmp_path / "blocker").write_text("a file where the folder should be")
    assert main(["export", "--map", str(tmp_path / "run.map"), "--out", str(tmp_path / "blocker")]) != 0
    assert "blocker" in capsys.readouterr().err


def test_add_arguments_requires_map_and_out():
    parser = argparse.ArgumentParser()
    export_cli.add_arguments(parser)
    args = parser.parse_args(["--map", "a.map", "--out", "d"])
    assert str(args.map) == "a.map" and str(args.out) == "d"
