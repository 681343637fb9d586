"""The whole chain without ROS: frames through the inference pipeline into the mapper.

``g3t map`` (g3t_ros.cli.map) and the accuracy benchmark run sequences through it; the ROS nodes
run the same two components on either side of DDS.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from g3t_ros.eval.budget import ChunkPoses
from g3t_ros.frame import Frame
from g3t_ros.inference.pipeline import InferencePipeline
from g3t_ros.io.trajectory import Trajectory
from g3t_ros.mapping.mapper import ChunkReport, Mapper


@dataclass
class MappedSequence:
    """What mapping a frame stream gave: the mapper, the pipeline (its counters), every chunk's
    poses as predicted, the mapper's report per chunk, the ground truth seen and the wall time."""

    mapper: Mapper
    pipeline: InferencePipeline
    chunks: list[ChunkPoses]
    reports: list[ChunkReport]
    ground_truth: Trajectory | None
    seconds: float


def map_sequence(frames: Iterable[Frame], pipeline: InferencePipeline, mapper: Mapper, max_frames: int | None = None,
                 after_each_chunk: Callable[[], object] = lambda: None) -> MappedSequence:
    """Feed ``frames`` (at most ``max_frames``) through ``pipeline`` into ``mapper``, flush,
    optimise; ``after_each_chunk`` runs after the mapper took each chunk (the ``g3t map`` command
    hands the freed heap back there: ``g3t_ros.allocator.release_free_heap``)."""
    t0 = time.perf_counter()
    gt, chunks, reports = [], [], []

    def add(preds) -> None:
        for pred in preds:
            chunks.append(ChunkPoses.of(pred))
            reports.append(mapper.add_chunk(pred))
            after_each_chunk()

    for n, frame in enumerate(frames):
        if max_frames is not None and n >= max_frames:
            break
        if frame.T_world_cam_gt is not None:
            gt.append((frame.stamp_ns, frame.T_world_cam_gt))
        add(pipeline.push(frame))
    add(pipeline.flush())
    mapper.optimize()
    ground_truth = (Trajectory(np.array([s for s, _ in gt], dtype=np.int64), np.array([T for _, T in gt]))
                    if gt else None)
    return MappedSequence(mapper, pipeline, chunks, reports, ground_truth, time.perf_counter() - t0)
