"""LoopDetector.release: a loop whose chunk could not be built frees its query's suppression
and retires the frames around its match."""
from __future__ import annotations

from test_inference_pipeline import _shifted, detected_loops, textured

from g3t_ros.inference.loops import LoopConfig, LoopDetector


def test_a_released_loop_no_longer_suppresses_and_its_match_is_retired():
    images = [textured(100 + i) for i in range(30)]
    images[25] = _shifted(images[3], 6, -4)  # revisit of keyframe 3
    images[26] = _shifted(images[3], 5, 3)   # again keyframe 3 (NMS would suppress it)
    images[27] = _shifted(images[10], 4, 2)  # revisit of keyframe 10
    detector = LoopDetector(LoopConfig(min_gap_keyframes=10, nms_keyframes=5))

    def release_keyframe_3(candidate) -> None:  # say the backend cannot track the frames around keyframe 3
        if candidate.match == 3:
            detector.release(candidate, radius=1)

    # 26 is not matched to the retired keyframe 3, and 27 is not suppressed by the released 25
    assert detected_loops(detector, images, release_keyframe_3) == [(25, 3), (27, 10)]
