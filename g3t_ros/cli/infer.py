"""``g3t infer IMAGES --checkpoint W --out OUT.npz``: G3T / VGGT feed-forward on images."""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from g3t_ros.model.infer import InferInputError, decode, load_images, write_confident_ply


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="model folder (config.json + model.safetensors), .safetensors or .pt")
    parser.add_argument("images", help="folder of images, or a .npy (S, 3, H, W) float array in [0, 1]")
    parser.add_argument("--out", required=True, help="output .npz")
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda[:i]")
    parser.add_argument("--model", default="g3t", choices=("g3t", "vggt"))
    parser.add_argument("--size", default="1b", help="model size of the checkpoint (1b | tiny)")
    parser.add_argument("--ply", default=None, metavar="PATH", help="also write the confident world points here")


def run(args: argparse.Namespace) -> int:
    from g3t_ros.io.atomic import write_atomic
    from g3t_ros.io.errors import InputError
    from g3t_ros.model.checkpoint import CheckpointError
    from g3t_ros.model.factory import resolve_device
    from g3t_ros.model.inference import NetworkOutOfMemory, load_for_inference, run_network

    try:
        images, names = load_images(args.images)
        device = resolve_device(args.device)
        model, report = load_for_inference(args.model, args.size, args.checkpoint, device)
    except (InputError, InferInputError, CheckpointError, ValueError) as exc:
        print(f"g3t infer: {exc}", file=sys.stderr)
        return 2
    print(report.summary())
    try:
        out = run_network(model, images, device)
    except NetworkOutOfMemory as exc:
        print(f"g3t infer: out of memory on {device} for {len(images)} images at "
              f"{images.shape[3]}x{images.shape[2]}: use fewer ({exc})", file=sys.stderr)
        return 1
    out.update(decode(args.model, out, *images.shape[2:]), image_names=np.array(names))
    out_path = pathlib.Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out_path, lambda f: np.savez(f, **out))  # the name as given (np.savez would add .npz)
    print(f"{len(images)} images at {images.shape[3]}x{images.shape[2]} on {device} -> {out_path}")
    if args.ply:
        n = write_confident_ply(args.ply, images, out["world_points"], out["world_points_conf"])
        print(f"{n} confident points -> {args.ply}")
    return 0
