"""Chunk bookkeeping, splat packing and the scene sync, on a real viser server (no browser)."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from app.config import AppConfig
from app.scene import SceneSync
from app.splats import (
    POINT_STD_M,
    Bounds,
    ChunkIndex,
    bounds_sample,
    colormap,
    floor_covariances,
    pack_rgba,
    pack_splats,
    palette_colours,
    RESERVE_CHUNKS,
    room_for,
    styled_colours,
    styled_covariances,
)


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


@pytest.fixture
def sync(server):
    palette = (np.arange(15, dtype=np.uint8).reshape(5, 3) * 17).astype(np.uint8)
    sc = SceneSync(server.scene, AppConfig(chunk_frames=4), palette, num_frames=12)
    yield sc
    sc.clear()


def snapshot_of(system, chunks, index):
    return system.snapshot(frame_ids=index.frame_ids_of(np.asarray(chunks)))


def test_chunk_index_maps_frames_to_chunks_and_back():
    idx = ChunkIndex(10)
    assert idx.chunk_of(np.array([0, 9, 10, 25])).tolist() == [0, 0, 1, 2]
    assert idx.chunks_of(np.array([31, 3, 5, 12, 3])).tolist() == [0, 1, 3]
    assert idx.frame_ids_of(np.array([2])).tolist() == list(range(20, 30))
    assert idx.chunks_of(np.zeros(0, np.int64)).size == 0
    rng = np.random.default_rng(0)
    fid = rng.integers(0, 95, size=1000)
    groups = idx.split(fid)
    assert sorted(groups) == sorted(set((fid // 10).tolist()))
    rows = np.concatenate(list(groups.values()))
    assert np.array_equal(np.sort(rows), np.arange(1000))
    for c, r in groups.items():
        assert np.all(fid[r] // 10 == c)
    with pytest.raises(ValueError, match="chunk_frames"):
        ChunkIndex(0)


def test_pack_splats_matches_visers_own_buffer(server):
    rng = np.random.default_rng(1)
    n = 257
    centers = rng.normal(size=(n, 3)).astype(np.float32)
    A = rng.normal(size=(n, 3, 3)).astype(np.float32) * 0.05
    cov = A @ A.transpose(0, 2, 1)
    rgb = rng.random((n, 3), dtype=np.float32)
    op = rng.random(n, dtype=np.float32)
    words = pack_rgba(rgb, op)
    rgba = words.view(np.uint8).reshape(n, 4)
    handle = server.scene.add_gaussian_splats("/test_pack", centers, cov, rgba[:, :3], rgba[:, 3:4])
    try:
        assert np.array_equal(handle.buffer, pack_splats(centers, cov, words))
        # And viser's float path gives the same colour bytes as pack_rgba.
        h2 = server.scene.add_gaussian_splats("/test_pack2", centers, cov, rgb, op[:, None])
        assert np.array_equal(h2.buffer[:, 7], words)
        h2.remove()
    finally:
        handle.remove()


def test_floor_and_colour_helpers():
    cov = np.zeros((2, 3, 3), np.float32)
    out = floor_covariances(cov, 0.001)
    assert np.allclose(np.diagonal(out, axis1=1, axis2=2), 1e-6) and out[0, 0, 1] == 0
    assert cov.max() == 0  # input untouched
    c = colormap(np.array([0.0, 1.0, 2.0, -1.0]))
    assert np.allclose(c[0], [68 / 255, 1 / 255, 84 / 255]) and np.allclose(c[1], [253 / 255, 231 / 255, 37 / 255])
    assert np.allclose(c[2], c[1]) and np.allclose(c[3], c[0])
    pal = np.array([[255, 0, 0], [0, 255, 0]], np.uint8)
    got = palette_colours(np.array([1, 0, 255, -1]), pal)
    assert np.allclose(got[:2], [[0, 1, 0], [1, 0, 0]]) and np.allclose(got[2:], 128 / 255)


def test_update_sends_only_the_touched_chunks(sync, fake_factory):
    run = fake_factory("fake:12")
    system, seq = run.system, run.sequence
    idx = sync.chunk_index
    for i in range(6):
        system.step(seq[i])
    stats = sync.update_chunks(np.array([0, 1]), snapshot_of(system, [0, 1], idx))
    per = fake_factory.per_frame
    assert stats.chunks_sent == 2 and stats.splats_sent == 6 * per and sync.num_splats == 6 * per
    assert sync.chunk_ids() == [0, 1]
    handle0, handle1 = sync.chunk(0).node, sync.chunk(1).node
    buf0 = handle0.buffer.copy()
    # Each node holds its chunk padded with invisible splats up to its room to grow; the
    # nodes of the chunks to come are made with the first one, as large, all padding.
    assert len(buf0) == room_for(4 * per) and np.all(buf0[4 * per:, 7] >> 24 == 0) and np.all(buf0[: 4 * per, 7] >> 24 > 0)
    assert sync.spare_chunk_ids() == list(range(2, RESERVE_CHUNKS))
    assert sync.browser_splats == RESERVE_CHUNKS * room_for(4 * per)
    system.step(seq[6])  # adds to chunk 1, recolours frame 5 (chunk 1)
    stats = sync.update_chunks(np.array([1]), snapshot_of(system, [1], idx))
    assert stats.chunks_sent == 1 and stats.splats_sent == 3 * per
    assert sync.chunk(0).node is handle0 and np.array_equal(handle0.buffer, buf0)
    assert sorted(set(sync.chunk(1).frame_id.tolist())) == [4, 5, 6]
    # Chunk 1 grew within its room: the same node, the same size in the browser.
    assert sync.chunk(1).node is handle1 and len(handle1.buffer) == room_for(4 * per)
    big = 3 * per + room_for(4 * per)
    grown = snapshot_of(system, [1], idx)
    grown = type(grown)(**{k: np.concatenate([v] * (big // (3 * per) + 1)) for k, v in vars(grown).items()})
    sync.update_chunks(np.array([1]), grown)
    assert sync.chunk(1).node is not handle1 and len(sync.chunk(1).node.buffer) == room_for(len(grown.means))
    # A chunk with no Gaussians left is removed; its node stays, all padding.
    empty = system.snapshot(frame_ids=np.array([999]))
    node1 = sync.chunk(1).node
    stats = sync.update_chunks(np.array([1]), empty)
    assert stats.chunks_removed == 1 and sync.chunk_ids() == [0] and 1 in sync.spare_chunk_ids()
    assert np.all(node1.buffer[:, 7] >> 24 == 0) and sync.num_splats == 4 * per
    with pytest.raises(ValueError, match="not asked for"):
        sync.update_chunks(np.array([1]), snapshot_of(system, [0], idx))


def test_colour_modes_come_from_the_cache(sync, fake_factory):
    run = fake_factory("fake:12")
    system, seq = run.system, run.sequence
    for i in range(5):
        system.step(seq[i])
    snap = snapshot_of(system, [0, 1], sync.chunk_index)
    sync.update_chunks(np.array([0, 1]), snap)
    c0 = sync.chunk(0)
    rgb_buf = c0.node.buffer.copy()
    assert np.array_equal(c0.colours, pack_rgba(c0.rgb, c0.opacities))
    stats = sync.set_colour_mode("Semantic")
    assert stats.splats_sent == sync.num_splats
    expect = pack_rgba(palette_colours(c0.labels, sync.palette), c0.opacities)
    n0 = len(c0.rgb)
    assert np.array_equal(c0.node.buffer[:n0, 7], expect) and np.array_equal(sync.chunk(0).colours, expect)
    assert np.array_equal(c0.node.buffer[:, :7], rgb_buf[:, :7])  # geometry untouched
    assert np.all(c0.node.buffer[n0:, 7] == 0)  # the padding stays invisible
    assert sync.chunk(0).cached_modes == ("RGB", "Semantic")
    sync.set_colour_mode("Age")
    ages = c0.frame_id / 11.0
    assert np.array_equal(c0.node.buffer[:n0, 7], pack_rgba(colormap(ages), c0.opacities))
    sync.set_colour_mode("RGB")
    assert np.array_equal(c0.node.buffer, rgb_buf)
    assert sync.set_colour_mode("RGB").splats_sent == 0
    with pytest.raises(ValueError, match="colour mode"):
        sync.set_colour_mode("Depth")
    # New chunks arrive in the current mode.
    sync.set_colour_mode("Opacity")
    system.step(seq[5])
    sync.update_chunks(np.array([1]), snapshot_of(system, [1], sync.chunk_index))
    c1 = sync.chunk(1)
    assert np.array_equal(c1.node.buffer[: len(c1.rgb), 7], pack_rgba(colormap(c1.opacities), c1.opacities))


def test_trajectory_chunks_resend_only_what_moved(sync):
    poses = {}
    for i in range(9):
        T = np.eye(4)
        T[0, 3] = 0.1 * i
        poses[i] = T
    assert sync.update_trajectory("estimated", poses) == 3  # frames 0-3, 4-7, 8
    assert sorted(sync.trajectory_nodes("estimated")) == [0, 1]  # chunk 2 has one point (8) but 7->8 is in chunk 1
    assert sync.update_trajectory("estimated", poses) == 0
    moved = dict(poses)
    moved[5] = poses[5].copy()
    moved[5][1, 3] = 0.2
    assert sync.update_trajectory("estimated", moved) == 1
    moved[4] = poses[4].copy()
    moved[4][1, 3] = 0.3
    assert sync.update_trajectory("estimated", moved) == 2  # the segment 3->4 lives in chunk 0
    seg = sync.trajectory_nodes("estimated")[1].points
    assert seg.shape == (4, 2, 3) and np.allclose(seg[0, 0], [0.4, 0.3, 0.0])


def test_keyframes_are_added_moved_and_removed(sync):
    sync.set_camera_model(np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]]), 32, 24)
    T0, T1 = np.eye(4), np.eye(4)
    T1[0, 3] = 1.0
    thumb = np.zeros((12, 16, 3), np.uint8)
    assert sync.update_keyframes({0: T0, 3: T1}, {0: thumb, 3: thumb}) == 2
    assert sync.update_keyframes({0: T0, 3: T1}, {}) == 0
    T1b = T1.copy()
    T1b[2, 3] = 0.5
    assert sync.update_keyframes({0: T0, 3: T1b}, {}) == 1
    assert np.allclose(sync.keyframe_node(3).position, [1.0, 0.0, 0.5])
    assert sync.update_keyframes({3: T1b}, {}) == 0 and sync.keyframe_ids() == [3]
    h = sync.keyframe_node(3)
    assert h.fov == pytest.approx(2 * np.arctan(12 / 30.0))


def test_the_browsers_splat_count_changes_only_when_nodes_are_made(sync, fake_factory):
    """Frame by frame, as the worker sends them (the newest chunk each frame): the total the
    browser holds changes when nodes for RESERVE_CHUNKS chunks are made, not per chunk."""
    frames = (2 * RESERVE_CHUNKS - 1) * sync.chunk_index.chunk_frames
    run = fake_factory(f"fake:{frames}")
    system, seq = run.system, run.sequence
    counts = []
    for i in range(frames):
        system.step(seq[i])
        newest = sync.chunk_index.chunks_of(np.array([i]))
        sync.update_chunks(newest, snapshot_of(system, newest, sync.chunk_index))
        if not counts or counts[-1] != sync.browser_splats:
            counts.append(sync.browser_splats)
    assert sync.chunk_ids() == list(range(2 * RESERVE_CHUNKS - 1)) and sync.spare_chunk_ids() == [2 * RESERVE_CHUNKS - 1] and sync.num_splats == frames * fake_factory.per_frame
    assert len(counts) == 2, counts
    # Hidden splats hide the spare nodes too, and a new session removes them.
    sync.set_layer_visible("splats", False)
    assert all(not sync.chunk(c).node.visible for c in sync.chunk_ids()) and not sync.spare_node(2 * RESERVE_CHUNKS - 1).visible
    sync.clear()
    assert sync.browser_splats == 0 and not sync.spare_chunk_ids()


def test_layers_hide_existing_and_new_nodes(sync, fake_factory):
    run = fake_factory("fake:12")
    system, seq = run.system, run.sequence
    system.step(seq[0])
    sync.update_chunks(np.array([0]), snapshot_of(system, [0], sync.chunk_index))
    sync.set_layer_visible("splats", False)
    assert not sync.chunk(0).node.visible
    for i in range(1, 5):
        system.step(seq[i])
    sync.update_chunks(np.array([0, 1]), snapshot_of(system, [0, 1], sync.chunk_index))
    assert not sync.chunk(1).node.visible
    sync.set_layer_visible("splats", True)
    assert all(sync.chunk(c).node.visible for c in sync.chunk_ids())
    with pytest.raises(ValueError, match="layer"):
        sync.set_layer_visible("mesh", True)


def test_splat_styles_scale_the_gaussians_or_draw_opaque_dots(sync, fake_factory):
    cov = np.tile(np.diag([0.01, 0.0004, 0.0001]).astype(np.float32), (3, 1, 1))
    assert np.allclose(styled_covariances(cov, "Gaussians", 2.0, 0.0), 4 * cov)
    dots = styled_covariances(cov, "Points", 1.0, 0.0)
    assert np.allclose(dots, np.eye(3) * POINT_STD_M**2)
    words = pack_rgba(np.full((3, 3), 0.5, np.float32), np.array([0.1, 0.5, 1.0], np.float32))
    assert np.all(styled_colours(words, "Points") >> 24 == 255) and np.array_equal(styled_colours(words, "Gaussians"), words)
    with pytest.raises(ValueError, match="splat shape"):
        styled_covariances(cov, "Blobs", 1.0, 0.0)
    run = fake_factory("fake:12")
    for i in range(5):
        run.system.step(run.sequence[i])
    sync.update_chunks(np.array([0, 1]), snapshot_of(run.system, [0, 1], sync.chunk_index))
    c0 = sync.chunk(0)
    n0 = len(c0.rgb)
    before = c0.node.buffer.copy()
    stats = sync.set_splat_style("Points", 1.0)
    assert stats.splats_sent == sync.num_splats and sync.splat_style == ("Points", 1.0)
    after = c0.node.buffer
    assert np.array_equal(after[:n0, :3], before[:n0, :3])  # the means stay
    assert np.all(after[:n0, 7] >> 24 == 255) and np.all(after[n0:, 7] == 0)  # opaque dots, invisible padding
    assert not np.array_equal(after[:n0, 4:7], before[:n0, 4:7])
    sync.set_splat_style("Gaussians", 1.0)
    assert np.array_equal(c0.node.buffer, before)
    assert sync.set_splat_style("Gaussians", 1.0).splats_sent == 0


def test_bounds_ignore_strays_and_weigh_chunks_by_size():
    rng = np.random.default_rng(0)
    room = rng.uniform([-2, -1, 0], [2, 1, 2.5], size=(5000, 3))
    strays = np.array([[40.0, 0.0, 1.0]] * 20)
    b = Bounds.of([(bounds_sample(room), len(room)), (strays, len(strays))])
    assert b.count == 5020 and np.all(b.hi < [2.1, 1.1, 2.6]) and np.all(b.lo > [-2.1, -1.1, -0.1])
    assert np.allclose(b.centre, [0.0, 0.0, 1.25], atol=0.15) and Bounds.of([]) is None
    assert len(bounds_sample(room)) == 256 and len(bounds_sample(room[:10])) == 10


def test_ground_grid_lies_under_the_map_and_follows_it(sync, fake_factory):
    run = fake_factory("fake:12")
    for i in range(5):
        run.system.step(run.sequence[i])
    up = np.array([0.0, -1.0, 0.0])  # the fake camera's up (OpenCV's -y)
    assert not sync.update_grid(up)  # no splats yet
    sync.update_chunks(np.array([0, 1]), snapshot_of(run.system, [0, 1], sync.chunk_index))
    assert sync.update_grid(up)
    b = sync.bounds()
    grid = sync.grid_node
    assert grid.position[1] == pytest.approx(b.hi[1])  # the floor: the lowest splats along up (-y)
    assert grid.width >= np.hypot(*(b.hi - b.lo)[[0, 2]])
    assert not sync.update_grid(up)  # nothing moved: not re-sent
    sync.set_layer_visible("grid", False)
    assert not grid.visible
    sync.clear()
    assert sync.grid_node is None
