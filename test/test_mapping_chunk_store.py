"""The chunk store's alignment-data budget: what is thinned, what stays, and that the mapper still
aligns, closes loops and round-trips its state with a thinned store."""
from __future__ import annotations

import numpy as np
import pytest
from test_mapping_scenes import Scene  # noqa: E402  (test helper module)

from g3t_ros.eval.metrics import evaluate_trajectories
from g3t_ros.mapping.chunk_store import ChunkStore, StoredChunk
from g3t_ros.mapping.mapper import Mapper, MapperConfig

H, W = 20, 24  # align grid of the synthetic chunks: 480 pixels a frame


def labelled_chunk(chunk_id: int, frames: np.ndarray, kind: str = "sequential") -> StoredChunk:
    """A chunk of keyframes ``frames`` whose pointmap pixel (r, c) of keyframe k holds (k, r, c):
    every stored value names the frame and align-grid pixel it came from."""
    n = len(frames)
    r, c = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    points = np.stack(np.broadcast_arrays(frames[:, None, None], r, c), axis=-1).astype(np.float32)
    return StoredChunk(chunk_id, kind, "gravity", True, 1_000 + frames.astype(np.int64), np.tile(np.eye(4), (n, 1, 1)),
                       np.tile(np.eye(3), (n, 1, 1)), points, np.ones((n, H, W), np.float32))


def frame_bytes(grid: int = 1) -> int:
    return len(range(0, H, grid)) * len(range(0, W, grid)) * 16


def test_budget_keeps_recent_chunks_whole_and_thins_old_ones_evenly():
    per_chunk = 10 * frame_bytes()
    budget = 6 * per_chunk
    store = ChunkStore(max_bytes=budget, keep_recent=2, min_frame_points=100)
    seq = [np.arange(s, s + 10) for s in range(0, 30 * 8, 8)]  # 30 chunks of 10, overlap 2
    for cid, frames in enumerate(seq):
        store.add(labelled_chunk(cid, frames))
        assert store.nbytes <= budget
        assert store.nbytes == sum(ch.points.nbytes + ch.conf.nbytes for ch in store.chunks.values())
    for cid in (28, 29):  # the newest two: every frame, full grid
        ch = store.chunks[cid]
        assert ch.grid == 1 and ch.kept.tolist() == list(range(10)) and ch.level == 0
    # Thinning happens only when over budget: chunk 27 (old since chunk 29 came) still fits whole.
    assert store.chunks[27].level == 0 and store.chunks[27].kept.size == 10
    old = [store.chunks[c] for c in range(27)]
    # The old chunks may hold about 3 chunks' worth: their 216 keyframes (the overlap frames only
    # in the newer chunk) at a quarter of the pixels (480 -> 120 a frame, >= 100, never 30) are
    # still too many, every other keyframe is not: level 3 = factor 4 = grid 2 x spacing 2.
    assert store.level == 3 and all(ch.level == 3 and ch.grid == 2 for ch in old)
    grid = 2
    kept = sorted(int(ch.stamps[i]) - 1_000 for ch in old for i in ch.kept)
    assert kept == list(range(0, 216, 2))
    assert store.counts["frames_coarsened"] > 0
    assert store.counts["frames_dropped"] == sum(10 - len(ch.kept) for ch in old)
    # what is kept is what went in, at those pixels
    for ch in old:
        frames = ch.stamps[ch.kept] - 1_000
        expected = labelled_chunk(0, frames).points[:, ::grid, ::grid]
        np.testing.assert_array_equal(ch.points, expected)
    # a new chunk sharing old frames gets the same pixels of them from shared()
    new = labelled_chunk(99, np.arange(38, 50))
    out = list(store.shared(new))
    assert [cid for cid, *_ in out] == [c for c in range(30) if set(store.chunks[c].stamps[store.chunks[c].kept])
                                         & set(new.stamps.tolist())]
    assert [cid for cid, *_ in out] == [4, 5, 6]  # 38 | 40, 42, 44, 46 | 48 (40, 41 in chunk 5, ...)
    for cid, new_pts, new_conf, old_pts, old_conf in out:
        np.testing.assert_array_equal(new_pts, old_pts)
        assert new_pts.shape[1:3] == store.chunks[cid].points.shape[1:3] and new_conf.shape == old_conf.shape


def test_unbounded_store_keeps_everything_and_a_full_recent_window_stops_thinning():
    store = ChunkStore()
    for cid in range(5):
        store.add(labelled_chunk(cid, np.arange(cid * 8, cid * 8 + 10)))
    assert store.level == 0 and store.nbytes == 5 * 10 * frame_bytes()
    tight = ChunkStore(max_bytes=1, keep_recent=2)
    tight.add(labelled_chunk(0, np.arange(10)))
    tight.add(labelled_chunk(1, np.arange(8, 18)))
    assert tight.level == 0 and tight.nbytes == 20 * frame_bytes()  # nothing is old enough to thin
    tight.add(labelled_chunk(2, np.arange(16, 26)))  # chunk 0 is old: thinned as far as it goes, then stop
    assert tight.chunks[0].kept.tolist() == [0] and tight.chunks[1].kept.size == 10
    with pytest.raises(ValueError):
        ChunkStore(max_bytes=-1)


def test_old_loop_chunks_keep_no_copies_of_frames_sequential_chunks_hold():
    store = ChunkStore(max_bytes=27 * frame_bytes(), keep_recent=1, min_frame_points=480)
    store.add(labelled_chunk(0, np.arange(10)))
    store.add(labelled_chunk(1, np.arange(8, 18)))
    store.add(labelled_chunk(2, np.array([0, 1, 16, 17]), kind="loop"))
    store.add(labelled_chunk(3, np.arange(16, 26)))
    assert store.level == 1  # duplicates were enough
    assert store.chunks[2].kept.size == 0 and store.chunks[0].kept.tolist() == list(range(8))
    assert store.chunks[1].kept.tolist() == list(range(8))  # 16, 17 live in chunk 3
    assert store.preferred_holder(1_000 + 1) == 0 and store.preferred_holder(1_000 + 16) == 3


# ---------------------------------------------------------------- the mapper with a thinned store

CFG = dict(align_stride=1, align_min_points=100, fix_scale="false", loop_kernel_param=3.0)
PERTURB = dict(noise=0.005, scale=0.01, drift_yaw_deg=3.0, drift_t=0.05)


@pytest.fixture(scope="module")
def loop_scene():
    return Scene(169, seed=2)  # 9 chunks, one lap: the last frames revisit the first


def test_a_loop_to_a_thinned_place_still_closes(loop_scene):
    chunks = loop_scene.chunks(PERTURB, seed=4)
    n = len(loop_scene.stamps)
    loop = loop_scene.loop_chunk(100, np.arange(0, 3), np.arange(n - 3, n), noise=0.002)
    per_chunk = chunks[0].points.nbytes + chunks[0].conf.nbytes
    results = {}
    # 5 chunks' worth: the newest two whole, the 126 keyframes of the 7 old ones every other one
    # (frames 0 and 2 of the loop's old end: 160 valid points; frame 0 alone has 80, too few)
    for budget_mb in (0.0, 5 * per_chunk / 2**20):
        mapper = Mapper(MapperConfig(**CFG, align_store_max_mb=budget_mb))
        assert all(mapper.add_chunk(c).accepted for c in chunks)
        report = mapper.add_chunk(loop)
        assert report.accepted and len(report.edges) >= 2, report
        results[budget_mb] = mapper
    full, thin = results.values()
    stats = thin.stats
    everything = sum(c.points.nbytes + c.conf.nbytes for c in chunks + [loop])
    assert stats["align_store_bytes"] <= 5 * per_chunk < full.stats["align_store_bytes"] == everything
    assert stats["align_frames_dropped"] > 0 and stats["align_store_level"] == 2
    assert full.stats["align_frames_dropped"] == 0 and full.stats["align_store_level"] == 0
    # 12x16 pointmaps: too few pixels to coarsen (min 100), so old frames are dropped instead
    assert stats["align_frames_coarsened"] == 0
    gt = loop_scene.gt_map_trajectory()
    ape_full = evaluate_trajectories(full.trajectory(), gt, align="simy3")["APE_t"]
    ape_thin = evaluate_trajectories(thin.trajectory(), gt, align="simy3")["APE_t"]
    assert ape_thin <= 1.1 * ape_full, (ape_thin, ape_full)


def test_a_thinned_store_round_trips_and_the_loaded_mapper_thins_alike(loop_scene, tmp_path):
    chunks = loop_scene.chunks(PERTURB, seed=4)
    per_chunk = chunks[0].points.nbytes + chunks[0].conf.nbytes
    config = MapperConfig(**CFG, align_store_max_mb=3.5 * per_chunk / 2**20)
    first = Mapper(config)
    for c in chunks[:6]:
        first.add_chunk(c)
    assert first.stats["align_frames_dropped"] > 0
    first.save(tmp_path / "state")
    loaded = Mapper.load(tmp_path / "state")
    assert loaded.stats == first.stats
    for cid, T in first.chunk_poses().items():  # re-solved on load: the last bits follow the CPU's float path
        np.testing.assert_allclose(loaded.chunk_poses()[cid], T, rtol=1e-12, atol=1e-12)

    def same_store(a: Mapper, b: Mapper) -> None:
        assert a.store.level == b.store.level and a.store.counts == b.store.counts
        assert a.store.chunks.keys() == b.store.chunks.keys()
        for cid, ca in a.store.chunks.items():
            cb = b.store.chunks[cid]
            assert (ca.grid, ca.level) == (cb.grid, cb.level)
            for name in ("kept", "points", "conf", "stamps", "T_chunk_cam"):
                np.testing.assert_array_equal(getattr(ca, name), getattr(cb, name))

    same_store(first, loaded)
    for c in chunks[6:]:
        assert first.add_chunk(c).accepted and loaded.add_chunk(c).accepted
    same_store(first, loaded)
    np.testing.assert_allclose(loaded.trajectory().T_world_cam, first.trajectory().T_world_cam, atol=1e-4)
