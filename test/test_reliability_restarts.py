"""Restarts: a mapper that crashes resumes from its state directory with nothing lost, and a state
write interrupted at any point never leaves a state that fails to load (g3t_ros.mapping.durable)."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import ros_helpers as rh

from g3t_ros.mapping.durable import DurableState, load_chunk, save_chunk
from g3t_ros.mapping.mapper import Mapper, MapperConfig
from g3t_ros.mapping.persistence import MapperStateError

CONFIG = MapperConfig(align_stride=1)  # align on every pixel of the small exact chunks


@pytest.fixture(scope="module")
def chunks():
    return rh.scene_chunks(n_frames=22, size=4, overlap=1)[0]  # 7 gravity-frame chunks, exact scene


def feed(state: DurableState, mapper: Mapper, preds) -> None:
    """What mapper_node does per chunk: journal on arrival, map, snapshot when due."""
    for pred in preds:
        if state.seen(pred.chunk_id):
            continue
        seq = state.record(pred)
        mapper.add_chunk(pred)
        state.handled(mapper, seq)


def uninterrupted(preds) -> Mapper:
    mapper = Mapper(CONFIG)
    for pred in preds:
        assert mapper.add_chunk(pred).accepted and mapper.stats["segments"] == 1
    return mapper


def assert_same_result(a: Mapper, b: Mapper, atol: float) -> None:
    ta, tb = a.trajectory(), b.trajectory()
    np.testing.assert_array_equal(ta.stamps_ns, tb.stamps_ns)
    np.testing.assert_allclose(ta.T_world_cam, tb.T_world_cam, atol=atol, rtol=0)
    (xa, ca), (xb, cb) = a.map_cloud(), b.map_cloud()
    assert len(xa) == len(xb) > 1000
    np.testing.assert_allclose(xa, xb, atol=atol, rtol=0)
    np.testing.assert_array_equal(ca, cb)


def test_chunk_file_round_trip_is_exact(tmp_path, chunks):
    path = tmp_path / "c.npz"
    save_chunk(path, chunks[2])
    back = load_chunk(path)
    for name in ("stamps", "points", "conf", "colors", "T_chunk_cam", "R_grav_cam", "intrinsics"):
        np.testing.assert_array_equal(getattr(back, name), getattr(chunks[2], name))
    assert (back.chunk_id, back.kind, back.frame, back.metric, back.depth) == (2, "sequential", "gravity", True, None)
    assert not list(tmp_path.glob(".tmp-*"))


def test_crash_without_snapshot_replays_the_journal_bit_exactly(tmp_path, chunks):
    state = DurableState(tmp_path / "state", snapshot_every=100)
    feed(state, state.recover(CONFIG), chunks[:4])
    del state  # the process dies: nothing but the directory survives
    state = DurableState(tmp_path / "state", snapshot_every=100)
    mapper = state.recover(CONFIG)
    assert state.stats["journal_replayed"] == 4 and len(mapper.store) == 4
    feed(state, mapper, chunks)  # redelivered history (0..3, ignored) plus the chunks missed
    assert mapper.stats["duplicates"] == 0
    ref = uninterrupted(chunks)
    assert_same_result(mapper, ref, atol=0.0)
    mapper.optimize(), ref.optimize()
    assert_same_result(mapper, ref, atol=0.0)


def test_crash_after_snapshots_resumes_from_the_snapshot(tmp_path, chunks):
    state = DurableState(tmp_path / "state", snapshot_every=2)
    feed(state, state.recover(CONFIG), chunks[:5])
    snaps = sorted(p.name for p in (tmp_path / "state" / "snapshots").iterdir())
    assert snaps == ["00000002", "00000004"]
    assert [p.name for p in sorted((tmp_path / "state" / "journal").iterdir())] == [
        "00000003-2.npz", "00000004-3.npz", "00000005-4.npz"]  # older entries pruned
    state = DurableState(tmp_path / "state", snapshot_every=2)
    mapper = state.recover(CONFIG)
    assert state.stats["snapshot_seq"] == 4 and state.stats["journal_replayed"] == 1 and len(mapper.store) == 5
    assert state.seen(0) and state.seen(4) and not state.seen(5)
    feed(state, mapper, chunks)
    ref = uninterrupted(chunks)
    mapper.optimize(), ref.optimize()  # the restored iSAM2 starts from the saved estimate: compare the optimum
    assert_same_result(mapper, ref, atol=1e-6)


def test_partial_writes_and_a_corrupt_snapshot_fall_back_to_the_previous_good_state(tmp_path, chunks):
    root = tmp_path / "state"
    state = DurableState(root, snapshot_every=2)
    feed(state, state.recover(CONFIG), chunks[:5])
    # What a crash mid-write leaves: a half-written journal file, a half-built snapshot, ...
    good = (root / "journal" / "00000005-4.npz").read_bytes()
    (root / "journal" / ".tmp-00000006-5.npz").write_bytes(good[: len(good) // 2])
    (root / "snapshots" / ".tmp-00000006" / "state").mkdir(parents=True)
    # ... and damage a crash cannot cause but a disk can: the newest snapshot truncated.
    npz = root / "snapshots" / "00000004" / "state" / "arrays.npz"
    npz.write_bytes(npz.read_bytes()[:1000])
    state = DurableState(root, snapshot_every=2)
    mapper = state.recover(CONFIG)
    assert state.stats["snapshots_unreadable"] == 1 and state.stats["snapshot_seq"] == 2
    assert state.stats["interrupted_writes_removed"] == 2
    assert state.stats["journal_replayed"] == 3 and len(mapper.store) == 5
    assert not list(root.rglob(".tmp-*"))
    feed(state, mapper, chunks)
    ref = uninterrupted(chunks)
    mapper.optimize(), ref.optimize()
    assert_same_result(mapper, ref, atol=1e-6)


def test_a_truncated_journal_entry_is_skipped_counted_and_taken_again(tmp_path, chunks):
    root = tmp_path / "state"
    state = DurableState(root, snapshot_every=100)
    feed(state, state.recover(CONFIG), chunks[:3])
    entry = root / "journal" / "00000003-2.npz"
    entry.write_bytes(entry.read_bytes()[:500])
    state = DurableState(root, snapshot_every=100)
    mapper = state.recover(CONFIG)
    assert state.stats["journal_unreadable"] == 1 and len(mapper.store) == 2 and not state.seen(2)
    with pytest.raises(MapperStateError):
        load_chunk(tmp_path / "missing.npz")
    feed(state, mapper, chunks)
    assert_same_result(mapper, uninterrupted(chunks), atol=0.0)


WRITER = """
import sys
sys.path.insert(0, {test_dir!r})
import ros_helpers as rh
from g3t_ros.mapping.durable import DurableState
from g3t_ros.mapping.mapper import Mapper, MapperConfig
chunks = rh.scene_chunks(n_frames=22, size=4, overlap=1)[0]
state = DurableState({root!r}, snapshot_every=1)
mapper = state.recover(MapperConfig(align_stride=1))
print("ready", flush=True)
for pred in chunks:
    mapper.add_chunk(pred)
    state.handled(mapper, state.record(pred))
seq = 100
while True:  # rewrite the snapshot over and over until killed
    seq += 1
    state.handled(mapper, seq)
"""


@pytest.mark.parametrize("delay_s", [0.05, 0.23, 0.61])
def test_killing_a_writer_midway_leaves_a_loadable_state(tmp_path, chunks, delay_s):
    """SIGKILL a process that rewrites its snapshot every ~30 ms, at three moments."""
    root = tmp_path / "state"
    proc = subprocess.Popen([sys.executable, "-c", WRITER.format(test_dir=str(rh.TEST_DIR), root=str(root))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.0 + delay_s)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    state = DurableState(root, snapshot_every=1)
    mapper = state.recover(CONFIG)
    assert state.stats["snapshots_unreadable"] == 0 and state.stats["journal_unreadable"] == 0
    feed(state, mapper, chunks)
    ref = uninterrupted(chunks)
    mapper.optimize(), ref.optimize()
    assert_same_result(mapper, ref, atol=1e-6)


# ---------------------------------------------------------------------- inference side

T0 = 1_700_000_000_000_000_000
DT = 33_333_333
MS = 1_000_000

def exact_frames(n: int):
    from g3t_ros.frame import Frame

    return [Frame(stamp_ns=T0 + k * DT, rgb=rh.test_rgb(k), depth=rh.test_depth(k), accel=np.array([0.0, 9.81, 0.0]),
                  K=rh.K_TEST) for k in range(n)]


@pytest.mark.parametrize("keyframe_every", [1, 3])
def test_a_resumed_pipeline_continues_the_chunks_of_a_stopped_one(tmp_path, keyframe_every):
    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
    from g3t_ros.inference.resume import load_resume_point, save_resume_point

    config = PipelineConfig(chunk_size=4, overlap=2, keyframe_every=keyframe_every, loops=False)
    frames = exact_frames(40)
    ref = InferencePipeline(rh.ExactBackend(), config)
    expected = [c for f in frames for c in ref.push(f)] + ref.flush()
    first = InferencePipeline(rh.ExactBackend(), config)
    before, cut = [], 0
    while len(before) < 3:  # stop right after the third chunk, as a node persisting after each chunk
        before += first.push(frames[cut])
        cut += 1
    save_resume_point(tmp_path / "inference.npz", *first.resume_point())
    resumed = InferencePipeline(rh.ExactBackend(), config)
    resumed.resume(*load_resume_point(tmp_path / "inference.npz"))
    after = [c for f in frames[cut:] for c in resumed.push(f)] + resumed.flush()
    got = before + after
    assert [c.chunk_id for c in got] == [c.chunk_id for c in expected] == list(range(len(expected)))
    for a, b in zip(got, expected):
        np.testing.assert_array_equal(a.stamps, b.stamps)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.colors, b.colors)
