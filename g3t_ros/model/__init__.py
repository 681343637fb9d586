"""The G3T and VGGT networks (torch), as published: configuration (``config``), layers, DINOv2
patch embedding, aggregator, DPT and camera heads, the full models (``vggt``, ``g3t``), building
and precision (``factory``), checkpoints (``checkpoint``, ``convert``), preprocessing, pose
decoding (``poses``), running them (``inference``; ``infer``: ``g3t infer``), memory estimates
and camera-to-gravity by Procrustes-RANSAC (``gravity_ransac``).

Importing this package does not import torch; the submodules that need it do.
"""
