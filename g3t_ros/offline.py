"""The whole chain without ROS: frames through the inference pipeline into the mapper.

``g3t map`` (g3t_ros.cli.map) and the accuracy benchmark set a run up with ``set_up_mapping``
and run it with ``map_sequence``; the ROS nodes run the same two components on either side of DDS.
``map_sequence`` also feeds one robot of a fleet (a later session against an earlier run,
``g3t_ros.mapping.sessions``).
"""
from __future__ import annotations

import pathlib
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from g3t_ros.backends.choice import BackendChoice
from g3t_ros.eval.budget import ChunkPoses
from g3t_ros.frame import Frame
from g3t_ros.inference.pipeline import InferencePipeline, PipelineConfig
from g3t_ros.io.cameras import CameraPreset, camera_of_source
from g3t_ros.io.sources import open_sequence, source_kind
from g3t_ros.io.trajectory import Trajectory
from g3t_ros.mapping.config import MapperConfig
from g3t_ros.mapping.fleet import Fleet, FleetRobot
from g3t_ros.mapping.mapper import ChunkReport, Mapper

MEDIA_KINDS = ("images", "video")  # colour-only sources: no camera.yaml or preset is looked up


@dataclass
class MappingSetup:
    """A run as ``g3t map`` makes it: the source's frames (not read yet), the camera the backend
    was given (None: from the frames' own intrinsics), the pipeline around the backend, the mapper."""

    frames: Iterator[Frame]
    camera: CameraPreset | None
    pipeline: InferencePipeline
    mapper: Mapper


def is_media(source: str | pathlib.Path) -> bool:
    """Whether ``source`` is an image folder or a video (raises SourceNotFoundError for neither
    these nor a TUM folder or bag)."""
    return source_kind(source) in MEDIA_KINDS


def set_up_mapping(source: str | pathlib.Path, choice: BackendChoice | None = None,
                   pipeline_config: PipelineConfig | None = None, mapper_config: MapperConfig | None = None,
                   **open_options) -> MappingSetup:
    """Open ``source`` and build its backend (``choice``, by default the declared one), pipeline and
    mapper.  The camera is ``choice.camera`` when set, else the source's (its ``camera.yaml`` or the
    preset its name names; none for image folders and videos).  ``open_options`` go to
    ``open_sequence`` (e.g. ``every``).  Raises ValueError, TypeError (a keyword the backend does
    not take), OSError (InputError) or BackendError."""
    choice = choice or BackendChoice()
    frames = open_sequence(source, **open_options)
    camera = choice.camera_preset() or (None if is_media(source) else camera_of_source(source))
    pipeline = InferencePipeline(choice.make(camera), pipeline_config or PipelineConfig())
    return MappingSetup(frames, camera, pipeline, Mapper(mapper_config or MapperConfig()))


@dataclass
class MappedSequence:
    """What mapping a frame stream gave: the mapper, the pipeline (its counters), every chunk's
    poses as predicted, the mapper's report per chunk, the ground truth seen and the wall time."""

    mapper: Mapper | FleetRobot
    pipeline: InferencePipeline
    chunks: list[ChunkPoses]
    reports: list[ChunkReport]
    ground_truth: Trajectory | None
    seconds: float


def map_sequence(frames: Iterable[Frame], pipeline: InferencePipeline, mapper: Mapper | FleetRobot,
                 max_frames: int | None = None,
                 after_each_chunk: Callable[[], object] = lambda: None) -> MappedSequence:
    """Feed ``frames`` (at most ``max_frames``) through ``pipeline`` into ``mapper`` (a Mapper, or one
    robot of a fleet), the keyframes' places after each chunk, flush, optimise; ``after_each_chunk``
    runs after the mapper took each chunk (the ``g3t map`` command hands the freed heap back there:
    ``g3t_ros.allocator.release_free_heap``)."""
    t0 = time.perf_counter()
    gt, chunks, reports = [], [], []

    def add(preds) -> None:
        for pred in preds:
            chunks.append(ChunkPoses.of(pred))
            reports.append(mapper.add_chunk(pred))
            after_each_chunk()
        mapper.add_places(pipeline.take_places())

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



def map_robots(frames: dict[str, Iterable[Frame]], pipelines: dict[str, InferencePipeline], fleet: Fleet,
               after_each_chunk: Callable[[str, ChunkReport], object] = lambda robot, report: None) -> dict:
    """Several robots at once without ROS: one frame of each robot in turn (as concurrent streams)
    through its pipeline into ``fleet`` (chunks, then their places), each flushed at its end, then
    ``fleet.optimize()``; ``after_each_chunk(robot, report)`` after each chunk.  Returns each
    robot's ground truth seen (a Trajectory, or None)."""
    streams = {robot: iter(f) for robot, f in frames.items()}
    gt: dict[str, list] = {robot: [] for robot in frames}

    def add(robot: str, preds) -> None:
        for pred in preds:
            after_each_chunk(robot, fleet.add_chunk(robot, pred))
        fleet.add_places(robot, pipelines[robot].take_places())

    while streams:
        for robot in list(streams):
            frame = next(streams[robot], None)
            if frame is None:
                add(robot, pipelines[robot].flush())
                del streams[robot]
                continue
            if frame.T_world_cam_gt is not None:
                gt[robot].append((frame.stamp_ns, frame.T_world_cam_gt))
            add(robot, pipelines[robot].push(frame))
    fleet.optimize()
    return {robot: Trajectory(np.array([s for s, _ in g], np.int64), np.array([T for _, T in g])) if g else None
            for robot, g in gt.items()}
