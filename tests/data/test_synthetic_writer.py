"""Writing synthetic scenes in the TUM layout: files, values, resumability, the CLI."""

import os

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gs4.data.synthetic import SyntheticSpec, open_synthetic, write_dataset
from gs4.data.synthetic.cli import main as synth_main
from gs4.errors import ConfigError

SIZE = dict(frames=3, width=48, height=36)


def _read_list(path):
    return [ln.split() for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]


def test_written_scene_matches_the_sequence(tmp_path):
    (scene_dir,) = write_dataset(tmp_path, scenes=1, first_seed=7, workers=1, **SIZE)
    assert scene_dir.name == "scene_0000007" and scene_dir.is_dir()
    rgb = _read_list(scene_dir / "rgb.txt")
    depth = _read_list(scene_dir / "depth.txt")
    gt = _read_list(scene_dir / "groundtruth.txt")
    assert len(rgb) == len(depth) == len(gt) == 3
    fx, fy, cx, cy = map(float, (scene_dir / "intrinsics.txt").read_text().split())
    seq = open_synthetic("seed=7,frames=3,width=48,height=36,threads=1")
    np.testing.assert_allclose([fx, fy, cx, cy], [seq.K[0, 0], seq.K[1, 1], seq.K[0, 2], seq.K[1, 2]], rtol=1e-6)
    for i, ((ts, rgb_name), (ts_d, depth_name), g) in enumerate(zip(rgb, depth, gt)):
        assert ts == ts_d == g[0] and float(ts) == pytest.approx(i / 30, abs=1e-6)
        f = seq[i]
        img = cv2.imread(str(scene_dir / rgb_name))[..., ::-1]
        assert np.abs(img.astype(float) / 255 - f.rgb).max() <= 0.5 / 255 + 1e-6
        d = cv2.imread(str(scene_dir / depth_name), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16
        np.testing.assert_allclose(d / 5000.0, f.depth, atol=1.01e-4)
        lab = cv2.imread(str(scene_dir / "label" / os.path.basename(rgb_name)), cv2.IMREAD_UNCHANGED)
        assert lab.dtype == np.uint8
        np.testing.assert_array_equal(lab.astype(np.int64), f.labels)
        t = np.array(g[1:4], float)
        qx, qy, qz, qw = map(float, g[4:8])
        T = f.T_world_camera
        np.testing.assert_allclose(t, T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(Rotation.from_quat([qx, qy, qz, qw]).as_matrix(), T[:3, :3], atol=1e-6)
    with np.load(scene_dir / "geometry.npz") as z:
        geo = seq.geometry()
        np.testing.assert_array_equal(z["triangles"], geo.triangles)
        np.testing.assert_array_equal(z["face_labels"], geo.face_labels)
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(scene_dir / "mesh.ply"))
    assert len(mesh.triangles) == len(geo.triangles) and mesh.has_vertex_colors()


def test_lead_reader_opens_written_scene(tmp_path):
    from gs4.data import open_sequence

    (scene_dir,) = write_dataset(tmp_path, scenes=1, first_seed=3, workers=1, **SIZE)
    seq = open_sequence(scene_dir)
    ref = open_synthetic("seed=3,frames=3,width=48,height=36")
    assert len(seq) == 3 and (seq.width, seq.height) == (48, 36)
    f, g = seq[1], ref[1]
    np.testing.assert_allclose(f.depth, g.depth, atol=1.01e-4)
    np.testing.assert_array_equal(f.labels, g.labels)
    np.testing.assert_allclose(f.T_world_camera, g.T_world_camera, atol=1e-5)
    np.testing.assert_allclose(f.K, g.K, atol=1e-5)
    geo = seq.geometry()
    assert geo is not None and len(geo.face_labels) == len(ref.geometry().face_labels)


def test_resume_skips_complete_scenes_and_replaces_partial_ones(tmp_path):
    first = write_dataset(tmp_path, scenes=1, workers=1, **SIZE)[0]
    stamp = (first / "rgb.txt").stat().st_mtime_ns
    stale = tmp_path / ".tmp_scene_0000001_999"
    (stale / "rgb").mkdir(parents=True)
    (stale / "rgb" / "half.png").write_bytes(b"partial")
    paths = write_dataset(tmp_path, scenes=2, workers=1, **SIZE)
    assert [p.name for p in paths] == ["scene_0000000", "scene_0000001"]
    assert (first / "rgb.txt").stat().st_mtime_ns == stamp  # not rewritten
    assert not stale.exists()
    assert len(list((paths[1] / "rgb").iterdir())) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene_0000000", "scene_0000001"]


def test_parallel_workers_write_the_same_data(tmp_path):
    a = write_dataset(tmp_path / "a", scenes=2, workers=2, frames=2, width=32, height=24)
    b = write_dataset(tmp_path / "b", scenes=2, workers=1, frames=2, width=32, height=24)
    for pa, pb in zip(a, b):
        for name in ("rgb.txt", "groundtruth.txt", "intrinsics.txt"):
            assert (pa / name).read_text() == (pb / name).read_text()
        for sub in ("depth", "label"):
            for fa in sorted((pa / sub).iterdir()):
                np.testing.assert_array_equal(cv2.imread(str(fa), cv2.IMREAD_UNCHANGED), cv2.imread(str(pb / sub / fa.name), cv2.IMREAD_UNCHANGED))


@pytest.mark.parametrize("key", ["scenes", "frames", "width", "height", "workers"])
def test_non_positive_counts_are_refused(tmp_path, key):
    kwargs = dict(scenes=1, frames=2, width=16, height=12, workers=1)
    kwargs[key] = 0
    with pytest.raises(ConfigError, match=key):
        write_dataset(tmp_path, **kwargs)
    assert not any(tmp_path.iterdir())


def test_cli_writes_and_reports_bad_input(tmp_path, capsys):
    rc = synth_main(["--out", str(tmp_path / "out"), "--scenes", "1", "--frames", "2", "--width", "32", "--height", "24", "--workers", "1", "--spec", "room=bathroom,noise=0"])
    assert rc == 0
    assert "wrote 1 scenes" in capsys.readouterr().out
    meta = (tmp_path / "out" / "scene_0000000" / "scene.json").read_text()
    assert '"room": "bathroom"' in meta and "depth_noise=0" in meta
    rc = synth_main(["--out", str(tmp_path / "bad"), "--scenes", "1", "--spec", "room=garage"])
    err = capsys.readouterr().err
    assert rc != 0 and "garage" in err and "living_room" in err and "\n" == err[-1] and err.count("\n") == 1
    rc = synth_main(["--out", str(tmp_path / "bad"), "--scenes", "0"])
    assert rc != 0 and "scenes" in capsys.readouterr().err


def test_base_spec_switches_reach_the_files(tmp_path):
    (scene_dir,) = write_dataset(tmp_path, scenes=1, workers=1, base=SyntheticSpec(room="kitchen", noise=False, rgb_noise=False, blur=False, jpeg=False, exposure=False, depth_noise=False), **SIZE)
    d = cv2.imread(str(next((scene_dir / "depth").iterdir())), cv2.IMREAD_UNCHANGED)
    assert (d == 0).mean() < 0.01  # clean depth: a closed room has a surface everywhere
