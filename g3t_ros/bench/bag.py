"""Benchmark: bz2 bag conversion and chunk read-ahead against the bz2 floor

``g3t bench bag [--bag BAG | --frames N] [--format ros1|ros2] [--compression C] [--json]``

* single_core_mb_s: the bag's chunks (read into memory first) decompressed one after another on
  this thread (MB of payload, i.e. decompressed chunk bytes, per second); cores: the usable
  cores; floor_mb_s = single_core_mb_s x cores, floor_seconds = payload_mb / floor_mb_s.
* parallel_seconds, parallel_mb_s: the same chunks decompressed on a pool of ``cores`` threads
  and nothing else: what the cores give in parallel (on a VM whose cores share a host core, or
  when other work runs, less than the floor).
* convert_seconds, convert_mb_s: ``g3t convert-bag`` of the bag (default to plain ROS 1) into a
  temporary folder; convert_floor_ratio = convert_seconds / floor_seconds (target 1.3),
  convert_parallel_ratio = convert_seconds / parallel_seconds.
  convert_cpu_share: this process's CPU seconds during the conversion / (its wall time x cores):
  near 1 when the conversion had every core, less when other work took some.
* read_seconds / read_ahead_seconds: one pass over every message (rosbags' ``messages()``), as
  ``g3t play``, ``g3t replay`` and ``g3t map`` read, without and with the read-ahead.
``--repeat N`` makes N rounds of the measurements and reports the round with the median
convert_floor_ratio (and every round's ratio): on a shared machine the speed of one core changes
from minute to minute, so each round's ratio compares runs made side by side.  The default bag:
N synthetic 640x480 frames (``g3t synth``) written with bz2 chunks.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import os
import pathlib
import resource
import shutil
import tempfile
import time

MB = 1e6


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bag", type=pathlib.Path, default=None,
                        help="a ROS 1 bag with bz2 chunks (default: synthetic)")
    parser.add_argument("--frames", type=int, default=30,
                        help="frames of the synthetic bag (default 30, about 65 MB)")
    parser.add_argument("--format", choices=("ros1", "ros2"), default="ros1", help="conversion output format")
    parser.add_argument("--compression", choices=("none", "lz4", "zstd"), default="none",
                        help="conversion output compression")
    parser.add_argument("--repeat", type=int, default=1,
                        help="rounds of measurements; the median round is reported (default 1)")


def compressed_chunks(bag: pathlib.Path) -> list[tuple[bytes, object]]:
    """(compressed bytes, decompressor) of every chunk of the ROS 1 bag ``bag``, in file order."""
    from g3t_ros.io.bags import open_reader

    reader = open_reader(bag)
    try:
        [bag1] = reader.readers
        with open(bag, "rb") as f:
            return [(os.pread(f.fileno(), c.datasize, c.datapos), c.decompressor) for c in bag1.chunks.values()]
    finally:
        reader.close()


def decompress_seconds(chunks, workers: int) -> tuple[int, float]:
    """(payload bytes, seconds) of decompressing ``chunks`` on this thread (``workers`` 1) or a pool."""
    started = time.perf_counter()
    if workers == 1:
        payload = sum(len(decompress(data)) for data, decompress in chunks)
    else:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            payload = sum(map(len, pool.map(lambda c: c[1](c[0]), chunks)))
    return payload, time.perf_counter() - started


def read_pass(bag: pathlib.Path, workers: int | None) -> float:
    """Seconds of one pass over every message of ``bag`` (``workers`` 0: without read-ahead)."""
    from g3t_ros.io.bag_selection import BagSelection

    selection = BagSelection(bag, workers=workers)
    started = time.monotonic()
    try:
        for _ in selection.messages():
            pass
    finally:
        selection.close()
    return time.monotonic() - started


def _process_cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def synthetic_bz2_bag(folder: pathlib.Path, frames: int) -> pathlib.Path:
    from g3t_ros.io.convert import convert_tum_folder
    from g3t_ros.synth.config import SynthConfig
    from g3t_ros.synth.dataset import write_dataset

    dataset = write_dataset(folder / "g3t_synth_fr1", SynthConfig(frames=frames), bag_name=None)
    return convert_tum_folder(dataset.folder, folder / "g3t_synth_fr1_bz2.bag", compress=True)


def measure(args: argparse.Namespace) -> dict:
    from g3t_ros.io.convert_bag import convert_bag
    from g3t_ros.io.readahead import usable_cores

    if args.bag is not None and args.bag.suffix != ".bag":
        raise SystemExit(f"g3t bench bag: --bag must be a ROS 1 .bag file, got {args.bag}")
    cores = usable_cores()
    runs = []
    with tempfile.TemporaryDirectory(prefix="g3t_bench_bag_") as tmp:
        bag = args.bag or synthetic_bz2_bag(pathlib.Path(tmp), args.frames)
        for run in range(max(1, args.repeat)):
            out = pathlib.Path(tmp) / (f"converted{run}.bag" if args.format == "ros1" else f"converted{run}")
            chunks = compressed_chunks(bag)
            compressed = sum(len(data) for data, _ in chunks)
            payload, one_core_s = decompress_seconds(chunks, 1)
            parallel_s = decompress_seconds(chunks, cores)[1]
            del chunks
            cpu_before = _process_cpu_seconds()
            stats = convert_bag(bag, out, fmt=args.format, compression=args.compression)
            convert_cpu_s = _process_cpu_seconds() - cpu_before
            if out.is_dir():
                shutil.rmtree(out)
            else:
                out.unlink()
            read_s, read_ahead_s = read_pass(bag, 0), read_pass(bag, None)
            floor_seconds = one_core_s / cores
            single_core_mb_s = payload / MB / one_core_s
            runs.append({
                "bag": str(args.bag or f"synthetic, {args.frames} frames"), "payload_mb": round(payload / MB, 1),
                "compressed_mb": round(compressed / MB, 1), "cores": cores,
                "single_core_mb_s": round(single_core_mb_s, 1), "floor_mb_s": round(single_core_mb_s * cores, 1),
                "floor_seconds": round(floor_seconds, 2), "parallel_seconds": round(parallel_s, 2),
                "parallel_mb_s": round(payload / MB / parallel_s, 1),
                "convert": f"{args.format}/{args.compression}", "convert_seconds": round(stats.seconds, 2),
                "convert_mb_s": round(payload / MB / stats.seconds, 1),
                "convert_floor_ratio": round(stats.seconds / floor_seconds, 2),
                "convert_parallel_ratio": round(stats.seconds / parallel_s, 2),
                "convert_decompress_cpu_seconds": round(stats.decompressed.cpu_seconds, 2),
                "convert_cpu_share": round(convert_cpu_s / (stats.seconds * cores), 2),
                "read_seconds": round(read_s, 2), "read_mb_s": round(payload / MB / read_s, 1),
                "read_ahead_seconds": round(read_ahead_s, 2), "read_ahead_mb_s": round(payload / MB / read_ahead_s, 1),
            })
    ratios = [r["convert_floor_ratio"] for r in runs]
    median = sorted(runs, key=lambda r: r["convert_floor_ratio"])[(len(runs) - 1) // 2]
    return {**median, "runs": len(runs), "convert_floor_ratios": ratios}
