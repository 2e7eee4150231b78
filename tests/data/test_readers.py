"""Dataset readers against the shared real samples and small folders written here."""

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gs4.camera import make_K
from gs4.data import detect_format, open_sequence, resize_frame
from gs4.data.frame import Frame
from gs4.data.single import shared_single_frames
from gs4.data.tum import associate
from gs4.errors import DataError

H, W = 24, 32


def _rgb(i):
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = 10 * i
    img[:, : W // 2, 1] = 200
    return img


def _depth_u16(scale, i):
    d = np.full((H, W), 1.5 + 0.1 * i, np.float64)
    d[:, W // 2 :] = 3.0
    d[0, 0] = 0.0
    return np.round(d * scale).astype(np.uint16)


def _write(path: Path, img):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def make_tum(root: Path, n=4, with_gt=True, with_labels=True, depth_offset=0.001):
    root.mkdir(parents=True)
    rgb_lines, depth_lines, gt_lines = ["# colour"], ["# depth"], ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(n):
        t = 100.0 + i / 30
        _write(root / "rgb" / f"{t:.6f}.png", _rgb(i))
        _write(root / "depth" / f"{t + depth_offset:.6f}.png", _depth_u16(5000, i))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + depth_offset:.6f} depth/{t + depth_offset:.6f}.png")
        # 90 degrees about y, moving along x
        gt_lines.append(f"{t:.6f} {0.1 * i} 0 0 0 0.7071068 0 0.7071068")
        if with_labels:
            lab = np.full((H, W), 255, np.uint8)
            lab[:, : W // 2] = 5
            _write(root / "label" / f"{t:.6f}.png", lab)
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if with_gt:
        (root / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    (root / "intrinsics.txt").write_text("30 31 15.5 11.5\n")
    return root


def make_scannet(root: Path, n=3):
    for i in range(n):
        big = cv2.resize(_rgb(i), (W * 2, H * 2), interpolation=cv2.INTER_NEAREST)
        _write(root / "color" / f"{i}.jpg", big)
        _write(root / "depth" / f"{i}.png", _depth_u16(1000, i))
        T = np.eye(4)
        T[0, 3] = 0.2 * i
        if i == 1:
            T[:] = -np.inf
        (root / "pose").mkdir(parents=True, exist_ok=True)
        np.savetxt(root / "pose" / f"{i}.txt", T)
        lab = np.full((H, W), 0, np.uint16)
        lab[:, : W // 2] = 39  # NYU40 otherfurniture
        lab[:, W // 2 :] = 5  # NYU40 chair
        _write(root / "label-filt" / f"{i}.png", lab)
    (root / "intrinsic").mkdir()
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", np.array([[30, 0, 15.5, 0], [0, 30, 11.5, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
    return root


def make_replica(root: Path, n=3):
    lines = []
    for i in range(n):
        _write(root / "results" / f"frame{i:06d}.jpg", _rgb(i))
        _write(root / "results" / f"depth{i:06d}.png", _depth_u16(6553.5, i))
        T = np.eye(4)
        T[2, 3] = 0.1 * i
        lines.append(" ".join(f"{v:.6f}" for v in T.reshape(-1)))
    (root / "traj.txt").write_text("\n".join(lines) + "\n")
    return root


def make_icl(root: Path, n=3):
    blocks = []
    for i in range(n):
        _write(root / "image" / f"{i:05d}.jpg", _rgb(i))
        _write(root / "depth" / f"{i:05d}.png", _depth_u16(1000, i))
        T = np.eye(4)
        T[1, 3] = 0.05 * i
        blocks.append(f"{i} {i} {i + 1}\n" + "\n".join(" ".join(f"{v:.8f}" for v in row) for row in T))
    (root / "traj.log").write_text("\n".join(blocks) + "\n")
    return root


# --- real samples ------------------------------------------------------------------


def test_icl_micro_opens_with_reference_poses(shared_data):
    seq = open_sequence(shared_data / "icl_livingroom1_micro")
    assert seq.format_name == "icl" and len(seq) == 211 and (seq.width, seq.height) == (640, 480)
    f = seq[0]
    np.testing.assert_allclose(f.K, make_K(525.0, 525.0, 319.5, 239.5))
    np.testing.assert_allclose(f.T_world_camera, np.eye(4), atol=1e-6)
    assert 0.5 < np.median(f.depth[f.depth > 0]) < 5.0
    last = seq[-1]
    assert last.index == 210 and np.linalg.norm(last.T_world_camera[:3, 3]) > 0.1


def test_icl_noisy5_uses_match_file_and_trajectory(shared_data):
    seq = open_sequence(shared_data / "icl_livingroom1_noisy5", width=320, height=240)
    assert len(seq) == 5 and seq.has_poses and not seq.has_labels
    f = seq[2]
    assert f.rgb.shape == (240, 320, 3) and f.depth.shape == (240, 320)
    np.testing.assert_allclose(f.K, make_K(262.5, 262.5, 159.5, 119.5))
    # the dataset's own world frame (not identity at frame 0)
    assert not np.allclose(seq[0].T_world_camera, np.eye(4))


def test_single_frames_decode_to_plausible_metres(shared_data):
    frames = shared_single_frames(shared_data)
    for name, f in frames.items():
        valid = f.depth > 0
        assert valid.mean() > 0.5, name
        assert 0.5 < np.median(f.depth[valid]) < 6.0, name


def test_nyu_conversion_matches_open3d(shared_data):
    o3d = pytest.importorskip("open3d")
    from gs4.data.single import nyu_raw_to_metres

    raw = cv2.imread(str(shared_data / "single_frames" / "NYU_depth.pgm"), cv2.IMREAD_UNCHANGED)
    color = np.zeros(raw.shape + (3,), np.uint8)
    ref = np.asarray(o3d.geometry.RGBDImage.create_from_nyu_format(o3d.geometry.Image(color), o3d.geometry.Image(raw)).depth)
    np.testing.assert_allclose(nyu_raw_to_metres(raw), ref, atol=1e-3)


# --- written layouts ---------------------------------------------------------------


def test_tum_reader_association_poses_labels(tmp_path):
    root = make_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")
    seq = open_sequence(root)
    assert seq.format_name == "tum" and len(seq) == 4 and seq.has_poses and seq.has_labels
    f = seq[1]
    np.testing.assert_allclose(f.K, make_K(30, 31, 15.5, 11.5))  # intrinsics.txt wins over the fr1 defaults
    assert f.depth[5, 5] == pytest.approx(1.6, abs=1e-3) and f.depth[0, 0] == 0.0
    np.testing.assert_allclose(f.T_world_camera[:3, 3], [0.1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(f.T_world_camera[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-6)
    assert set(np.unique(f.labels)) == {5, 255}
    assert not (root / "rgb.txt.tmp").exists()


def test_tum_defaults_from_folder_name(tmp_path):
    root = make_tum(tmp_path / "rgbd_dataset_freiburg3_office", n=2)
    (root / "intrinsics.txt").unlink()
    np.testing.assert_allclose(open_sequence(root).K, make_K(535.4, 539.2, 320.1, 247.6))


def test_association_tolerance():
    assert associate([0.0, 1.0, 2.0], [0.01, 1.5, 2.019], 0.02) == [(0, 0), (2, 2)]
    assert associate([0.0, 0.001], [0.0005], 0.02) == [(0, 0)] or associate([0.0, 0.001], [0.0005], 0.02) == [(1, 0)]


def test_tum_unassociable_counts_fail(tmp_path):
    root = make_tum(tmp_path / "tum", depth_offset=0.5)
    with pytest.raises(DataError, match="no colour/depth pairs"):
        open_sequence(root)


def test_scannet_reader_resizes_colour_maps_labels_and_invalid_poses(tmp_path):
    seq = open_sequence(make_scannet(tmp_path / "scene0000_00"))
    assert seq.format_name == "scannet" and (seq.width, seq.height) == (W, H) and not seq.has_poses
    f0, f1 = seq[0], seq[1]
    assert f0.rgb.shape == (H, W, 3)
    assert f1.T_world_camera is None  # ScanNet's -inf marker
    assert f0.labels[0, 0] == 19 and f0.labels[0, -1] == 4  # otherfurniture, chair
    assert f0.depth[5, 5] == pytest.approx(1.5, abs=1e-3)


def test_replica_reader(tmp_path):
    seq = open_sequence(make_replica(tmp_path / "room0"))
    assert seq.format_name == "replica" and len(seq) == 3
    f = seq[2]
    assert f.depth[5, 5] == pytest.approx(1.7, abs=1e-3)
    np.testing.assert_allclose(f.T_world_camera[2, 3], 0.2, atol=1e-6)


def test_icl_written_layout_and_detection(tmp_path):
    root = make_icl(tmp_path / "icl")
    assert detect_format(root) == "icl"
    seq = open_sequence(root, width=16, height=12)
    f = seq[1]
    assert f.rgb.shape == (12, 16, 3)
    np.testing.assert_allclose(f.K, [[262.5 / 20, 0, (319.5 + 0.5) / 40 - 0.5], [0, 525 / 40, (239.5 + 0.5) / 40 - 0.5], [0, 0, 1]])


def test_resize_scales_intrinsics_and_keeps_depth_edges():
    depth = np.zeros((8, 8), np.float32)
    depth[:, :4] = 1.0
    depth[:, 4:] = 5.0
    f = Frame(rgb=np.zeros((8, 8, 3), np.float32), depth=depth, K=make_K(8, 8, 3.5, 3.5))
    r = resize_frame(f, 4, 4)
    assert set(np.unique(r.depth)) <= {1.0, 5.0}  # no invented depth across the edge
    np.testing.assert_allclose(r.K, make_K(4, 4, 1.5, 1.5))


# --- bad input ---------------------------------------------------------------------


def test_missing_and_unknown_folders(tmp_path):
    with pytest.raises(DataError, match="no such folder"):
        open_sequence(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="unknown dataset layout"):
        open_sequence(tmp_path / "empty")


def test_truncated_image_names_file(tmp_path):
    root = make_tum(tmp_path / "tum")
    victim = sorted((root / "rgb").iterdir())[2]
    victim.write_bytes(victim.read_bytes()[:40])
    seq = open_sequence(root)
    with pytest.raises(DataError, match=victim.name):
        seq[2]


def test_wrong_depth_type_and_all_zero_depth(tmp_path):
    root = make_tum(tmp_path / "tum")
    d = sorted((root / "depth").iterdir())
    _write(d[0], np.zeros((H, W, 3), np.uint8))
    _write(d[1], np.zeros((H, W), np.uint16))
    seq = open_sequence(root)
    with pytest.raises(DataError, match="uint16"):
        seq[0]
    with pytest.raises(DataError, match="all zero"):
        seq[1]


def test_malformed_and_non_rigid_poses(tmp_path):
    root = make_tum(tmp_path / "a")
    (root / "groundtruth.txt").write_text("100.0 0 0 0 0 0 0\n")
    with pytest.raises(DataError, match=r"groundtruth.txt:1: malformed pose line"):
        open_sequence(root)
    (root / "groundtruth.txt").write_text("100.0 0 0 0 0 0 0 2\n")
    with pytest.raises(DataError, match="not a rigid pose"):
        open_sequence(root)
    icl = make_icl(tmp_path / "icl")
    text = (icl / "traj.log").read_text().replace("1.00000000", "2.00000000", 1)
    (icl / "traj.log").write_text(text)
    with pytest.raises(DataError, match="not a rigid transform"):
        open_sequence(icl)


def test_colour_depth_count_mismatch(tmp_path):
    root = make_icl(tmp_path / "icl")
    (root / "depth" / "00002.png").unlink()
    with pytest.raises(DataError, match="cannot be paired"):
        open_sequence(root)


def test_readers_write_nothing_into_the_data_folder(tmp_path):
    root = make_tum(tmp_path / "tum")
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    seq = open_sequence(root, width=16, height=12)
    list(seq)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


def test_cli_info_and_one_line_errors(shared_data, tmp_path):
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    ok = subprocess.run([sys.executable, "-m", "gs4.cli", "info", str(shared_data / "icl_livingroom1_noisy5")], capture_output=True, text=True, env=env)
    assert ok.returncode == 0 and "frames: 5" in ok.stdout and "icl" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "gs4.cli", "info", str(tmp_path / "missing")], capture_output=True, text=True, env=env)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "no such folder" in bad.stderr and "Traceback" not in bad.stderr
