"""The colour-onto-depth warp of unregistered sensors: recovered on scenes with a known
misregistration, the identity on registered ones, applied by the 7-Scenes reader."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gs4.data import open_sequence
from gs4.data.colour_alignment import ColourAlignment, estimate_colour_alignment

W, H = 320, 240


def _scene(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Registered colour [H, W, 3] and depth [H, W]: a far wall with boxes in front, each
    surface its own colour with a little texture, so colour edges lie on the depth edges."""
    rng = np.random.default_rng(seed)
    depth = np.full((H, W), 3.0, np.float32)
    rgb = np.empty((H, W, 3), np.float32)
    rgb[:] = rng.uniform(0.2, 0.8, 3)
    for _ in range(6):
        x0, y0 = int(rng.integers(20, W - 80)), int(rng.integers(20, H - 70))
        w, h = int(rng.integers(30, 70)), int(rng.integers(30, 60))
        depth[y0 : y0 + h, x0 : x0 + w] = rng.uniform(1.0, 2.5)
        rgb[y0 : y0 + h, x0 : x0 + w] = rng.uniform(0.1, 0.9, 3)
    rgb += rng.normal(0.0, 0.01, rgb.shape).astype(np.float32)
    return np.clip(rgb, 0.0, 1.0), depth


def _misregister(rgb: np.ndarray, a: ColourAlignment) -> np.ndarray:
    """Colour as a camera related to the depth camera by ``a`` films it: the colour pixel
    a.matrix() @ p shows what depth pixel p sees."""
    return cv2.warpAffine(rgb, a.matrix(), (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_a_known_misregistration_is_recovered_and_undone():
    truth = ColourAlignment(0.9, (-6.0, 2.0), (W, H))
    scenes = [_scene(s) for s in range(4)]
    found = estimate_colour_alignment([(_misregister(rgb, truth), depth) for rgb, depth in scenes])
    assert found.scale == pytest.approx(0.9, abs=0.006)
    assert found.shift[0] == pytest.approx(-6.0, abs=1.0) and found.shift[1] == pytest.approx(2.0, abs=1.0)
    assert found.score > 1.2 * found.identity_score and "scale 0.9" in found.describe()
    rgb, depth = scenes[0]
    seen = _misregister(rgb, truth)
    inner = np.s_[20:-20, 20:-20]
    before = np.abs(seen - rgb)[inner].mean()
    after = np.abs(found.warp(seen) - rgb)[inner].mean()
    assert after < 0.3 * before


def test_registered_and_edgeless_frames_keep_their_colour():
    scenes = [_scene(s) for s in range(4, 8)]
    same = estimate_colour_alignment(scenes)
    assert same.is_identity and same.warp(scenes[0][0]) is scenes[0][0] and "did not raise" in same.describe()
    flat = [(rgb, np.full((H, W), 2.0, np.float32)) for rgb, _ in scenes]
    edgeless = estimate_colour_alignment(flat)
    assert edgeless.is_identity and "too few depth edges" in edgeless.describe()


def test_the_7scenes_reader_warps_colour_onto_depth(tmp_path):
    truth = ColourAlignment(0.92, (5.0, -3.0), (W, H))
    root = tmp_path / "seq-01"
    root.mkdir()
    scenes = [_scene(s) for s in range(10, 14)]
    for i, (rgb, depth) in enumerate(scenes):
        seen = _misregister(rgb, truth)
        cv2.imwrite(str(root / f"frame-{i:06d}.color.png"), cv2.cvtColor((seen * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / f"frame-{i:06d}.depth.png"), (depth * 1000).astype(np.uint16))
        np.savetxt(root / f"frame-{i:06d}.pose.txt", np.eye(4))
    seq = open_sequence(root)
    a = seq.colour_alignment
    assert a.scale == pytest.approx(0.92, abs=0.006) and a.shift[0] == pytest.approx(5.0, abs=1.0)
    assert "colour warped onto depth" in seq.describe()["colour_alignment"]
    inner = np.s_[20:-20, 20:-20]
    f = seq[1]
    assert np.abs(f.rgb - scenes[1][0])[inner].mean() < 0.3 * np.abs(_misregister(scenes[1][0], truth) - scenes[1][0])[inner].mean()


def test_7scenes_colour_is_the_kinect_colour_camera_seen_from_the_depth_camera(shared_data):
    """RedKitchen's colour camera has a focal length about 0.9 of the depth camera's 585 px
    (the Kinect's colour camera: about 525 px) and sits a few pixels to the side."""
    seq = open_sequence(shared_data / "7scenes_redkitchen_first400", width=320, height=240)
    a = seq.colour_alignment
    assert 0.86 < a.scale < 0.94 and abs(a.shift[0]) > 2.0 and a.score > 1.5 * a.identity_score
