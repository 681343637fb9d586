"""``g3t convert-vggt VGGT OUT``: a G3T initialisation checkpoint (published layout) from VGGT weights."""
from __future__ import annotations

import argparse
import sys

from g3t_ros.model.convert import convert_vggt_state_dict, save_state_dict


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("vggt_checkpoint", help="VGGT weights: model.pt, model.safetensors or the model folder")
    parser.add_argument("output", help="where to write the G3T state dict (.safetensors, else torch.save)")
    parser.add_argument("--size", default="1b", help="model size of the checkpoint (1b | tiny)")


def run(args: argparse.Namespace) -> int:
    from g3t_ros.model.checkpoint import CheckpointError, load_state_dict_strict, read_state_dict
    from g3t_ros.model.factory import build_model

    try:
        vggt_state = read_state_dict(args.vggt_checkpoint)
        report = load_state_dict_strict(build_model("vggt", args.size, init="empty"),
                                        {k: v.to("meta") for k, v in vggt_state.items()},
                                        source=args.vggt_checkpoint)
        g3t_state = convert_vggt_state_dict(vggt_state)
        load_state_dict_strict(build_model("g3t", args.size, init="empty"),
                               {k: v.to("meta") for k, v in g3t_state.items()}, source="converted state dict")
        save_state_dict(g3t_state, args.output)
    except (CheckpointError, ValueError, OSError) as exc:
        print(f"g3t convert-vggt: {exc}", file=sys.stderr)
        return 2
    print(f"{report.summary()}; wrote G3T initialisation ({len(g3t_state)} tensors) to {args.output}")
    return 0
