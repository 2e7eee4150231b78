"""The frame loop: selection, stepping, finish, save / resume, on the real system and tiny data."""

import numpy as np
import pytest

from gs4.errors import DataError, GS4Error
from gs4.slam.config import load_system_config
from gs4.slam.runner import FrameReadError, SequenceRunner, select_frames

W, H = 80, 60
DATA = "synthetic:seed=3,frames=8"


def _config(**overrides):
    base = {"predictor.kind": "backprojection", "tracker.kind": "gt", "data.width": W, "data.height": H, "optimiser.iterations": 1}
    return load_system_config(None, {**base, **overrides})


def test_select_frames_takes_every_stride_th_up_to_frames():
    assert select_frames(10) == list(range(10))
    assert select_frames(10, frames=4, stride=3) == [0, 3, 6, 9]
    assert select_frames(10, frames=0, stride=4) == [0, 4, 8]
    assert select_frames(3, frames=5) == [0, 1, 2]
    with pytest.raises(GS4Error, match="stride"):
        select_frames(10, stride=0)


def test_steps_record_what_the_frames_carried_and_finish_runs_once():
    run = SequenceRunner.open(DATA, _config(**{"data.stride": 2}))
    assert run.indices == (0, 2, 4, 6) and len(run) == 4 and run.next_index == 0 and run.finish().warnings == ()
    seen = []
    while not run.done:
        frame, result = run.step()
        seen.append(frame.index)
        assert result.frame_index == frame.index and result.tracking_ok
    assert seen == [0, 2, 4, 6] == run.processed and run.position == 4 and run.next_index is None
    assert sorted(run.system.trajectory()) == seen  # frames keep their index: stride leaves gaps
    seq = run.sequence
    assert sorted(run.reference) == seen and all(np.array_equal(run.reference[i], seq[i].T_world_camera) for i in seen)
    assert run.timestamps == {i: seq[i].timestamp for i in seen}
    assert run.optimised_at and set(run.optimised_at) <= set(seen)
    with pytest.raises(GS4Error, match="every selected frame"):
        run.step()
    before = run.system.optimisation_runs
    run.finish()
    assert run.system.optimisation_runs > before  # the final optimisation runs
    after = run.system.optimisation_runs
    assert len(run.finish().moved_frame_ids) == 0 and run.system.optimisation_runs == after  # only once
    run.reset()
    assert run.position == 0 and run.processed == [] and run.reference == {} and run.system.num_gaussians == 0
    run.close()
    with pytest.raises(GS4Error, match="closed"):
        run.step()


class _Recording:
    """A sequence that records which thread read which frame; frame ``broken`` raises
    DataError ``fails`` times before it can be read."""

    def __init__(self, seq, broken=-1, fails=0):
        self.seq, self.K, self.width, self.height, self.class_names = seq, seq.K, seq.width, seq.height, seq.class_names
        self.broken, self.fails, self.reads = broken, fails, []

    def __len__(self):
        return len(self.seq)

    def __getitem__(self, i):
        import threading

        self.reads.append((i, threading.current_thread().name))
        if i == self.broken and self.fails > 0:
            self.fails -= 1
            raise DataError(f"frame {i}: image truncated")
        return self.seq[i]


def test_an_unreadable_frame_stops_the_runner_where_it_was():
    from gs4.data import open_sequence

    seq = _Recording(open_sequence(DATA, width=W, height=H), broken=2, fails=1)
    run = SequenceRunner.open(DATA, _config(), sequence=seq)
    run.step()
    run.step()  # reads frame 2 ahead, which fails; the error belongs to frame 2's step
    with pytest.raises(FrameReadError, match="image truncated") as err:
        run.step()
    assert err.value.index == 2 and run.position == 2 and run.processed == [0, 1]
    frame, _ = run.step()  # read again, now readable
    assert frame.index == 2 and run.processed == [0, 1, 2]
    run.close()


def test_the_next_frame_is_read_ahead_once_in_the_background():
    from gs4.data import open_sequence

    seq = _Recording(open_sequence(DATA, width=W, height=H))
    run = SequenceRunner.open(DATA, _config(**{"data.stride": 2}), sequence=seq)
    while not run.done:
        run.step()
    # Each frame once, nothing past the end; every frame after the first read by the read-ahead thread.
    assert [i for i, _ in seq.reads] == [0, 2, 4, 6]
    assert not seq.reads[0][1].startswith("gs4-read-ahead") and all(name.startswith("gs4-read-ahead") for _, name in seq.reads[1:])
    run.reset()
    seq.reads.clear()
    frame, _ = run.step()  # after a reset the first frame again, read now
    assert frame.index == 0 and seq.reads[0][0] == 0 and not seq.reads[0][1].startswith("gs4-read-ahead")
    run.close()


def test_save_and_resume_continue_after_the_last_frame(tmp_path):
    cfg = _config(**{"data.frames": 6})
    first = SequenceRunner.open(DATA, cfg)
    for _ in range(3):
        first.step()
    first.save(tmp_path / "map.pt")
    saved_traj = first.system.trajectory()

    second = SequenceRunner.open(DATA, _config(**{"data.frames": 6}))
    second.resume(tmp_path / "map.pt")
    assert second.position == 3 and second.next_index == 3 and second.processed == [0, 1, 2] and second.resumed_frames == 3
    assert sorted(second.reference) == [0, 1, 2] and sorted(second.timestamps) == [0, 1, 2]
    assert second.system.num_gaussians == first.system.num_gaussians
    while not second.done:
        second.step()
    traj = second.system.trajectory()
    assert sorted(traj) == list(range(6))
    for i in (0, 1):
        np.testing.assert_allclose(traj[i], saved_traj[i])

    elsewhere = SequenceRunner.open("synthetic:seed=3,frames=2", _config())
    # the saved run's last frame (2) is not a frame of a 2-frame sequence
    with pytest.raises(DataError, match="last processed frame"):
        elsewhere.resume(tmp_path / "map.pt")
