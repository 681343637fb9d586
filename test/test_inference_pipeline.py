"""Keyframes, chunker, loop detection and the streaming inference pipeline (no ROS)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from g3t_ros.backends.base import Backend, BackendError
from g3t_ros.chunk import ChunkPrediction
from g3t_ros.features import OrbExtractor
from g3t_ros.frame import Frame
from g3t_ros.inference.chunker import Chunker
from g3t_ros.inference.keyframes import KeyframeArchive, KeyframeSelector
from g3t_ros.inference.loops import LoopConfig, LoopDetector, appearance_descriptor
from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig

H, W = 48, 64


def textured(seed: int, h: int = 240, w: int = 320) -> np.ndarray:
    """A random blob texture with plenty of ORB corners."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.uint8)
    for _ in range(250):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        if rng.random() < 0.5:
            cv2.circle(img, centre, int(rng.integers(3, 15)), colour, -1)
        else:
            cv2.rectangle(img, centre, (centre[0] + int(rng.integers(4, 25)), centre[1] + int(rng.integers(4, 25))),
                          colour, -1)
    return img


def orb_features(rgb: np.ndarray):
    """The ORB features the pipeline extracts for a keyframe with this image (the defaults)."""
    return Frame(0, rgb).orb(OrbExtractor())


def frame(stamp_ns: int, rgb: np.ndarray | None = None) -> Frame:
    if rgb is None:
        rgb = np.full((H, W, 3), stamp_ns % 251, np.uint8)
    depth = np.full(rgb.shape[:2], 2.0, np.float32)
    return Frame(stamp_ns=stamp_ns, rgb=rgb, depth=depth, K=np.eye(3))


class RecordingBackend(Backend):
    """Returns a metric gravity chunk whose camera i sits at x = stamp seconds (exact odometry)."""

    name = "recording"

    def __init__(self, cut: dict[int, int] | None = None, fail: set[int] | None = None):
        self.calls: list[tuple[int, str, list[int]]] = []
        self.prepared: list[tuple[int, int]] = []  # (stamp, predict calls made before it)
        self.cut = cut or {}
        self.fail = fail or set()

    def prepare(self, frame):
        self.prepared.append((frame.stamp_ns, len(self.calls)))

    def predict(self, frames, chunk_id, kind="sequential"):
        stamps = [f.stamp_ns for f in frames]
        self.calls.append((chunk_id, kind, stamps))
        if len(self.calls) - 1 in self.fail:
            raise BackendError("injected failure")
        n = self.cut.get(len(self.calls) - 1, len(frames))
        h, w = frames[0].rgb.shape[:2]
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, 0, 3] = (np.array(stamps[:n]) - stamps[0]) * 1e-9
        info = {"cut_at": n} if n < len(frames) else {}
        return ChunkPrediction(
            chunk_id=chunk_id, kind=kind, stamps=np.array(stamps[:n], np.int64), frame="gravity",
            points=np.zeros((n, h, w, 3), np.float32), conf=np.ones((n, h, w), np.float32),
            colors=np.stack([f.rgb for f in frames[:n]]), T_chunk_cam=T,
            R_grav_cam=np.tile(np.eye(3), (n, 1, 1)), intrinsics=np.tile(np.eye(3), (n, 1, 1)),
            metric=True, info=info)


def test_chunker_boundaries_follow_step_and_overlap():
    chunker = Chunker(size=5, overlap=2)
    chunks = [c for c in (chunker.push(i) for i in range(12)) if c]
    assert chunks == [[0, 1, 2, 3, 4], [3, 4, 5, 6, 7], [6, 7, 8, 9, 10]]
    assert chunker.flush() == [9, 10, 11]
    assert chunker.flush() is None


def test_chunker_flush_without_fresh_frames_emits_nothing():
    chunker = Chunker(size=4, overlap=1)
    assert [chunker.push(i) for i in range(4)][-1] == [0, 1, 2, 3]
    assert chunker.flush() is None  # frame 3 is already in a chunk


@pytest.mark.parametrize("size,overlap", [(1, 0), (5, 5), (5, -1)])
def test_chunker_rejects_bad_parameters(size, overlap):
    with pytest.raises(ValueError):
        Chunker(size, overlap)


def test_keyframe_selector_every_k_and_skips_bad_stamps():
    selector = KeyframeSelector(every=3)
    stamps = [10, 20, 30, 30, 25, 40, 50, 60, 70]
    accepted = [s for s in stamps if selector.accept(frame(s))]
    assert accepted == [10, 40, 70]
    assert selector.skipped_stamps == 2


@pytest.mark.parametrize("rate_hz,interval_s,step", [(10.0, 0.1, 1), (10.0, 0.15, 2), (30.0, 0.15, 5), (30.0, 0.1, 3)])
def test_keyframe_selector_by_time_tolerates_stamp_jitter(rate_hz, interval_s, step):
    """Stamps 1 ms early or late around a fixed rate: every step-th frame, as without jitter (a
    frame short of the interval by at most a quarter of its stamp step is on time)."""
    rng = np.random.default_rng(0)
    stamps = (np.arange(60) / rate_hz * 1e9 + rng.uniform(-1e6, 1e6, 60)).astype(np.int64)
    selector = KeyframeSelector(every=0, interval_s=interval_s)
    accepted = [i for i, s in enumerate(stamps) if selector.accept(frame(int(s)))]
    assert accepted == list(range(0, 60, step))


def test_keyframe_archive_keeps_depth_lossless_in_tum_units_and_colour_close():
    rgb = textured(3, 60, 80)
    depth = np.round(np.random.default_rng(1).uniform(0.5, 4.0, (60, 80)) * 5000) / 5000
    depth = depth.astype(np.float32)
    depth[5, 7] = np.nan
    archive = KeyframeArchive()
    archive.add(7, Frame(123, rgb, depth, accel=np.array([0.0, 9.8, 0.0]), K=np.eye(3)))
    back = archive.get(7)
    assert back.stamp_ns == 123 and back.rgb.shape == rgb.shape
    assert np.abs(back.rgb.astype(int) - rgb).mean() < 3.0  # JPEG quality 95
    assert np.isnan(back.depth[5, 7]) and np.isnan(back.depth).sum() == 1
    np.testing.assert_allclose(back.depth, depth, atol=1e-6, equal_nan=True)
    np.testing.assert_array_equal(back.accel, [0.0, 9.8, 0.0])


def test_pipeline_chunks_share_overlap_stamps_and_flush_covers_the_tail():
    backend = RecordingBackend()
    pipeline = InferencePipeline(backend, PipelineConfig(chunk_size=5, overlap=2, keyframe_every=2, loops=False))
    out = []
    for i in range(25):
        out += pipeline.push(frame(1_000 + i * 100))
    out += pipeline.flush()
    keyframe_stamps = [1_000 + i * 100 for i in range(0, 25, 2)]  # 13 keyframes
    assert [p.stamps.tolist() for p in out] == [
        keyframe_stamps[0:5], keyframe_stamps[3:8], keyframe_stamps[6:11], keyframe_stamps[9:13]]
    assert [p.chunk_id for p in out] == [0, 1, 2, 3]
    assert pipeline.stats["keyframes"] == 13 and pipeline.stats["chunks"] == 4
    # every keyframe prepared once, before the chunk that completes with it is predicted
    assert [stamp for stamp, _ in backend.prepared] == keyframe_stamps
    assert [calls for _, calls in backend.prepared] == [0] * 5 + [1] * 3 + [2] * 3 + [3] * 2


def test_pipeline_restarts_after_a_cut_and_counts_failures():
    backend = RecordingBackend(cut={0: 3}, fail={2})
    pipeline = InferencePipeline(backend, PipelineConfig(chunk_size=5, overlap=2, keyframe_every=1, loops=False))
    out = []
    for i in range(14):
        out += pipeline.push(frame(i + 1))
    calls = [stamps for _, _, stamps in backend.calls]
    # chunk 0 tracked only 3 frames: the next chunk starts at the lost frame, after the last
    # tracked one (so that it can bridge the gap)
    assert calls[0] == [1, 2, 3, 4, 5] and out[0].stamps.tolist() == [1, 2, 3]
    assert calls[1] == [3, 4, 5, 6, 7]
    assert calls[2] == [6, 7, 8, 9, 10]  # failed: skipped and counted
    assert calls[3] == [9, 10, 11, 12, 13]
    assert [p.stamps[0] for p in out] == [1, 3, 9]
    assert pipeline.stats["chunk_cuts"] == 1 and pipeline.stats["backend_failures"] == 1


class DepthBackend(RecordingBackend):
    """RecordingBackend that needs depth, as the rgbd backend does."""

    def missing_input(self, frame):
        return "depth" if frame.depth is None else None


def test_a_keyframe_without_depth_costs_that_keyframe_not_its_chunk():
    backend = DepthBackend()
    pipeline = InferencePipeline(backend, PipelineConfig(chunk_size=5, overlap=2, keyframe_every=1, loops=False))
    out = []
    for i in range(1, 13):
        f = frame(i)
        if i in (3, 8):
            f.depth = None
        out += pipeline.push(f)
    # 3 and 8 never reach the backend (nor its prepare); every chunk keeps its full size
    assert [p.stamps.tolist() for p in out] == [[1, 2, 4, 5, 6], [5, 6, 7, 9, 10]]
    assert 3 not in [s for s, _ in backend.prepared] and 8 not in [s for s, _ in backend.prepared]
    stats = pipeline.stats
    assert stats["keyframes_without_depth"] == 2 and stats["keyframes"] == 10 and stats["chunks"] == 2


def test_a_chunk_with_too_few_tracked_keyframes_is_skipped_and_counted():
    # chunk_size 10 -> at least ceil(0.3 x 10) = 3 tracked keyframes; call 0 tracks 2 of 10 (a cut)
    backend = RecordingBackend(cut={0: 2})
    pipeline = InferencePipeline(backend, PipelineConfig(chunk_size=10, overlap=3, keyframe_every=1, loops=False))
    assert pipeline.min_chunk_keyframes == 3
    out = []
    for i in range(1, 20):
        out += pipeline.push(frame(i))
    out += pipeline.flush()
    calls = [stamps for _, _, stamps in backend.calls]
    assert calls[0] == list(range(1, 11)) and calls[1] == list(range(2, 12))  # restarted at the cut
    assert [p.stamps[0] for p in out] == [2, 9, 16]  # chunk 0 (2 frames) skipped, the rest published
    assert [p.chunk_id for p in out] == [1, 2, 3]  # ids stay unique
    assert pipeline.stats["chunks_too_few_keyframes"] == 1 and pipeline.stats["chunks"] == 3


def test_pipeline_skips_invalid_frames_with_a_count():
    config = PipelineConfig(chunk_size=3, overlap=1, keyframe_every=1, loops=False)
    pipeline = InferencePipeline(RecordingBackend(), config)
    bad = [Frame(1, np.zeros((H, W), np.uint8)), Frame(2, np.zeros((H, W, 3), np.float32)),
           Frame(3, np.zeros((4, 4, 3), np.uint8))]
    for f in bad:
        assert pipeline.push(f) == []
    assert pipeline.stats["frames_invalid"] == 3 and pipeline.stats["keyframes"] == 0


def test_appearance_descriptor_is_exposure_invariant_and_discriminative():
    img = textured(1)
    brighter = cv2.convertScaleAbs(img, alpha=1.0, beta=40)
    same = appearance_descriptor(img) @ appearance_descriptor(brighter)
    other = appearance_descriptor(img) @ appearance_descriptor(textured(2))
    assert same > 0.9 and other < 0.5


def _shifted(img: np.ndarray, dx: int, dy: int) -> np.ndarray:
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REFLECT)


def detected_loops(detector: LoopDetector, images: list, on_candidate=lambda candidate: None) -> list[tuple]:
    """(query, match) of every loop ``detector`` reports while the images arrive as keyframes."""
    found = []
    for i, img in enumerate(images):
        detector.add(img, orb_features(img))
        candidate = detector.detect(i)
        if candidate:
            found.append((candidate.query, candidate.match))
            on_candidate(candidate)
    return found


def test_loop_detector_finds_the_revisit_and_respects_gap_and_nms():
    images = [textured(100 + i) for i in range(30)]
    images[25] = _shifted(images[3], 6, -4)  # revisit of keyframe 3
    images[26] = _shifted(images[4], 5, 3)   # and of keyframe 4 (suppressed by NMS)
    images[8] = _shifted(images[2], 3, 3)    # too recent to count as a loop
    detector = LoopDetector(LoopConfig(min_gap_keyframes=10, nms_keyframes=5))
    assert detected_loops(detector, images) == [(25, 3)]


def test_pipeline_emits_loop_chunk_with_frames_around_both_ends():
    images = [textured(200 + i, 120, 160) for i in range(40)]
    images[34] = _shifted(images[5], 4, 2)
    backend = RecordingBackend()
    config = PipelineConfig(chunk_size=8, overlap=2, keyframe_every=1, loop_chunk_size=3,
                            loop=LoopConfig(min_gap_keyframes=12))
    pipeline = InferencePipeline(backend, config)
    out = []
    for i, img in enumerate(images):
        out += pipeline.push(Frame(1_000 + i, img, np.full(img.shape[:2], 2.0, np.float32), K=np.eye(3)))
    out += pipeline.flush()
    loops = [p for p in out if p.kind == "loop"]
    assert len(loops) == 1
    assert loops[0].stamps.tolist() == [1_004, 1_005, 1_006, 1_033, 1_034, 1_035]
    assert loops[0].info["loop"]["query"] == 34 and loops[0].info["loop"]["match"] == 5
    sequential = [set(p.stamps.tolist()) for p in out if p.kind == "sequential"]
    for stamp in loops[0].stamps:  # every loop-chunk frame also lies in a sequential chunk
        assert any(stamp in s for s in sequential)
    assert pipeline.stats["loop_chunks"] == 1


def test_each_keyframe_is_extracted_once_and_its_chunks_get_the_same_features(monkeypatch):
    """A backend whose ``prepare`` leaves no features: the pipeline extracts each keyframe's once,
    from the image as delivered, and every chunk's frames carry those very objects, the loop chunk's
    frames (back from the archive) included."""
    seen = []  # (kind, stamps, features carried) of each predict call

    class FeatureRecordingBackend(RecordingBackend):
        def predict(self, frames, chunk_id, kind="sequential"):
            seen.append((kind, [f.stamp_ns for f in frames], [f.orb_features for f in frames]))
            return super().predict(frames, chunk_id, kind)

    extracted = []
    extract = OrbExtractor.__call__

    def recording_extract(self, gray):
        extracted.append(extract(self, gray))
        return extracted[-1]

    monkeypatch.setattr(OrbExtractor, "__call__", recording_extract)
    images = [textured(200 + i, 120, 160) for i in range(40)]
    images[34] = _shifted(images[5], 4, 2)
    config = PipelineConfig(chunk_size=8, overlap=2, keyframe_every=1, loop=LoopConfig(min_gap_keyframes=12))
    pipeline = InferencePipeline(FeatureRecordingBackend(), config)
    for i, img in enumerate(images):
        pipeline.push(Frame(1_000 + i, img, np.full(img.shape[:2], 2.0, np.float32), K=np.eye(3)))
    pipeline.flush()
    assert len(extracted) == 40
    by_stamp = dict(zip(range(1_000, 1_040), map(id, extracted)))
    assert [kind for kind, _, _ in seen].count("loop") == 1
    for kind, stamps, features in seen:
        assert [id(f) for f in features] == [by_stamp[s] for s in stamps], kind


def test_a_loop_chunk_the_backend_cannot_build_frees_nearby_queries():
    class NoLoopBackend(RecordingBackend):
        def predict(self, frames, chunk_id, kind="sequential"):
            if kind == "loop":
                self.calls.append((chunk_id, kind, [f.stamp_ns for f in frames]))
                raise BackendError("cannot track the loop's frames")
            return super().predict(frames, chunk_id, kind)

    images = [textured(200 + i, 120, 160) for i in range(40)]
    images[34] = _shifted(images[5], 4, 2)   # revisit of keyframe 5: its loop chunk fails
    images[36] = _shifted(images[12], 3, 3)  # within NMS of 34: only tried once 34 is released
    backend = NoLoopBackend()
    config = PipelineConfig(chunk_size=8, overlap=2, keyframe_every=1, loop_chunk_size=3,
                            loop=LoopConfig(min_gap_keyframes=12, nms_keyframes=5))
    pipeline = InferencePipeline(backend, config)
    out = []
    for i, img in enumerate(images):
        out += pipeline.push(Frame(1_000 + i, img, np.full(img.shape[:2], 2.0, np.float32), K=np.eye(3)))
    out += pipeline.flush()
    loop_calls = [stamps for _, kind, stamps in backend.calls if kind == "loop"]
    assert loop_calls == [[1_004, 1_005, 1_006, 1_033, 1_034, 1_035], [1_011, 1_012, 1_013, 1_035, 1_036, 1_037]]
    assert not [p for p in out if p.kind == "loop"] and pipeline.stats["loop_chunks"] == 0


class PointmapBackend(RecordingBackend):
    """RecordingBackend whose pointmap pixel (u, v) of frame i holds (u, v, stamp), confidence 1, at
    half the image resolution (as a network's pointmap is not at the image's)."""

    def predict(self, frames, chunk_id, kind="sequential"):
        pred = super().predict(frames, chunk_id, kind)
        n, (h, w) = pred.num_frames, frames[0].size_hw
        v, u = np.mgrid[0:h // 2, 0:w // 2]
        pred.points = np.stack([np.broadcast_to(u, (n, h // 2, w // 2)), np.broadcast_to(v, (n, h // 2, w // 2)),
                                np.broadcast_to(pred.stamps[:, None, None], (n, h // 2, w // 2))],
                               axis=-1).astype(np.float32)
        pred.conf = np.ones((n, h // 2, w // 2), np.float32)
        pred.colors = pred.colors[:, ::2, ::2]
        return pred


def test_pipeline_makes_one_place_per_keyframe_from_its_first_chunk_at_its_keypoints():
    backend = PointmapBackend()
    pipeline = InferencePipeline(backend, PipelineConfig(chunk_size=5, overlap=2, keyframe_every=1, loops=False))
    frames = [Frame(stamp_ns=100 + i, rgb=textured(i), depth=np.full((240, 320), 2.0, np.float32), K=np.eye(3))
              for i in range(11)]
    places, chunks = [], []
    for f in frames:
        chunks += pipeline.push(f)
        places += pipeline.take_places()
    chunks += pipeline.flush()
    places += pipeline.take_places()
    assert [p.stamp_ns for p in places] == [f.stamp_ns for f in frames]  # each keyframe once, in order
    first_chunk = {s: c.chunk_id for c in reversed(chunks) for s in c.stamps.tolist()}
    assert [p.chunk_id for p in places] == [first_chunk[p.stamp_ns] for p in places]
    for place, f in zip(places, frames):
        uv = np.rint((orb_features(f.rgb).uv + 0.5) * 0.5 - 0.5)  # the default: each axis scaled
        assert place.count == len(uv) > 50 and np.all(place.xyz_chunk[:, 2] == f.stamp_ns)  # its own frame's points
        np.testing.assert_array_equal(place.xyz_chunk[:, :2], uv)  # sampled at each keypoint
    assert pipeline.stats["places"] == len(frames)
    off = InferencePipeline(PointmapBackend(), PipelineConfig(chunk_size=5, overlap=2, keyframe_every=1, loops=False,
                                                              places=False))
    for f in frames:
        off.push(f)
    assert off.take_places() == [] and off.stats["places"] == 0


def test_backends_map_keypoints_onto_their_pointmap_grid():
    from g3t_ros.backends.network import G3TBackend
    from g3t_ros.model.preprocess import crop_resize_for

    uv = np.array([[0.0, 0.0], [319.0, 239.0], [100.5, 20.25]])
    np.testing.assert_array_equal(RecordingBackend().pointmap_uv(uv, (240, 320), (240, 320)), uv)  # rgbd: same grid
    np.testing.assert_allclose(RecordingBackend().pointmap_uv(uv, (240, 320), (120, 160)), (uv + 0.5) / 2 - 0.5)
    for hw in ((480, 640), (640, 480)):  # landscape: resized; portrait: resized and centre-cropped
        net = crop_resize_for(*hw)
        np.testing.assert_allclose(G3TBackend.pointmap_uv(None, uv, hw, net.net_hw), net.pixels_to_network(uv))
