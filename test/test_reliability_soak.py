"""Long runs: the keyframe archive's memory budget and a short soak of pipeline + mapper (the
mapper's stored alignment pointmaps have their budget too: test_mapping_chunk_store.py).

The full 2,000-keyframe soak is a benchmark (``g3t bench soak``); here a 300-keyframe run at
160x120 checks the same figures with the same code.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from g3t_ros.frame import Frame
from g3t_ros.inference.keyframes import KeyframeArchive


def noise_frame(i: int, h: int = 32, w: int = 40) -> Frame:
    rgb = np.random.default_rng(i).integers(0, 256, (h, w, 3), dtype=np.uint8)  # incompressible: near-constant size
    return Frame(stamp_ns=1_000 + i, rgb=rgb, depth=None)


def test_archive_budget_thins_old_keyframes_evenly_and_keeps_the_recent_ones():
    one = KeyframeArchive()
    one.add(0, noise_frame(0))
    per_frame = one.nbytes
    budget = 20 * per_frame
    archive = KeyframeArchive(max_bytes=budget, keep_recent=6)
    for i in range(200):
        archive.add(i, noise_frame(i))
        assert archive.nbytes <= budget
    kept = sorted(archive._store)
    recent = [i for i in kept if i >= 199 - 6]
    old = [i for i in kept if i < 199 - 6]
    assert recent == list(range(193, 200))  # the newest keep_recent + 1 are all there
    assert archive.spacing > 1 and all(i % archive.spacing == 0 for i in old)
    assert old[0] == 0 and old == list(range(0, old[-1] + 1, archive.spacing))  # even cover of the history
    assert archive.thinned == 200 - len(kept)
    assert archive.nearest(archive.spacing + 1) == archive.spacing  # an old place still has a frame
    assert archive.nearest(195) == 195
    # A kept old frame decodes as the frame that went in (colour is JPEG: close, not exact).
    back = archive.get(old[1])
    assert back.stamp_ns == noise_frame(old[1]).stamp_ns
    own, other = (np.abs(back.rgb.astype(int) - noise_frame(k).rgb).mean() for k in (old[1], old[1] + 1))
    assert own < other / 3


def test_archive_without_budget_keeps_everything_and_recent_overflow_stops_thinning():
    archive = KeyframeArchive()
    for i in range(50):
        archive.add(i, noise_frame(i))
    assert len(archive) == 50 and archive.spacing == 1
    tight = KeyframeArchive(max_bytes=1, keep_recent=100)  # nothing is old enough to drop
    for i in range(10):
        tight.add(i, noise_frame(i))
    assert len(tight) == 10 and tight.spacing == 1 and tight.thinned == 0
    with pytest.raises(ValueError):
        KeyframeArchive(max_bytes=-1)


@pytest.mark.slow
def test_short_soak_memory_and_queues_stay_bounded():
    # A fresh process, as `g3t bench soak` runs: its memory is the pipeline's and mapper's alone,
    # not whatever the suite's earlier tests (and pytest's log capture) left on the heap.
    run = subprocess.run([sys.executable, "-m", "g3t_ros.cli", "bench", "soak", "--json", "--keyframes", "300",
                          "--checkpoints", "100", "200", "300", "--archive-max-mb", "4", "--align-store-max-mb", "2"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    figures = json.loads(run.stdout)
    assert figures["keyframes"] == 300 and figures["chunks"] >= 10
    assert figures["chunks_rejected"] <= 0.2 * figures["chunks"]
    first, last = figures["samples"]["100"], figures["samples"]["300"]
    # Generous: the first loop closures (batch solves and map merges) raise
    # the allocator's high-water mark once; after them growth is small.
    assert figures["rss_ratio"] <= 1.35, figures
    assert figures["rss_mb_at_300"] <= 1.15 * figures["rss_mb_at_200"], figures
    assert last["archive_mb"] <= 4.0 and figures["archive_spacing"] > 1
    assert last["archive_keyframes"] < 300
    # ~8 MB of alignment pointmaps unbounded: thinned to the budget, the drops counted
    assert last["align_store_mb"] <= 2.0 and first["align_store_mb"] <= 2.0
    assert figures["align_store_level"] >= 1 and figures["align_frames_dropped"] > 0
    assert figures["pending_keyframes_max"] < 25  # the chunker buffer never exceeds one chunk
    assert last["map_points"] >= first["map_points"] > 0


def test_pipeline_closes_a_loop_to_a_thinned_place_with_the_nearest_archived_frames():
    from test_inference_pipeline import RecordingBackend, _shifted, textured

    from g3t_ros.inference.loops import LoopConfig
    from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig

    images = [textured(200 + i, 120, 160) for i in range(40)]
    images[34] = _shifted(images[4], 4, 2)
    frames = [Frame(1_000 + i, img, np.full(img.shape[:2], 2.0, np.float32), K=np.eye(3))
              for i, img in enumerate(images)]
    sizes = []
    for f in frames:
        probe = KeyframeArchive()
        probe.add(0, f)
        sizes.append(probe.nbytes)
    # Room for the 17 keyframes kept as recent plus ~6 old ones: the old ones get spacing 4.
    budget_mb = (sum(sorted(sizes)[-17:]) + 6.5 * np.mean(sizes)) / 2**20
    config = PipelineConfig(chunk_size=8, overlap=2, keyframe_every=1, loop_chunk_size=3, archive_max_mb=budget_mb,
                            loop=LoopConfig(min_gap_keyframes=12))
    pipeline = InferencePipeline(RecordingBackend(), config)
    out = []
    for f in frames:
        out += pipeline.push(f)
    out += pipeline.flush()
    stats = pipeline.stats
    assert stats["archive_spacing"] == 4 and stats["archive_bytes"] <= budget_mb * 2**20
    loops = [p for p in out if p.kind == "loop"]
    assert len(loops) == 1 and loops[0].info["loop"]["match"] == 4
    # keyframes 3 and 5 were thinned: the old end is keyframe 4 alone
    assert loops[0].stamps.tolist() == [1_004, 1_033, 1_034, 1_035]
