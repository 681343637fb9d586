"""Loading VGGT / G3T weights strictly, with errors that say what is wrong.

A checkpoint is one of (``resolve_checkpoint``):
- a model folder as Hugging Face's ``PyTorchModelHubMixin`` writes it (``thatbrguy/g3t``,
  ``facebook/VGGT-1B``): ``model.safetensors`` (or ``pytorch_model.bin``, or VGGT-1B's
  ``model.pt``) beside ``config.json``; the tensors' names and shapes are what is checked;
- a ``.safetensors`` file, memory-mapped;
- a ``torch.save``-d file (``.pt``, ``.pth``, ``.bin``): a state dict, or one under "model" or
  "state_dict"; memory-mapped where the format allows.

Damaged files are an error, never silently wrong weights: a zip checkpoint's entries are checked
against their CRC-32; a safetensors file's header and byte ranges are checked by the safetensors
package, and its SHA-256 where Hugging Face recorded one (a cache blob is named by it, a
``--local-dir`` download keeps it in ``.cache/huggingface/download/NAME.metadata``).

VGGT's track head is not part of these models (neither G3T nor the pipeline uses tracks): its
``track_head.*`` tensors are dropped explicitly and reported in ``LoadReport.ignored``.
Everything else must match exactly: no missing key, no unexpected key, no shape mismatch,
otherwise ``CheckpointError`` lists them.  A G3T checkpoint in this project's earlier layout
(``relative_camera_head``) is converted on load and reported (``LoadReport.converted``).
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import re
import zipfile
from dataclasses import dataclass, field

import torch
from torch import nn

IGNORED_PREFIXES = ("track_head.",)
FOLDER_WEIGHTS = ("model.safetensors", "pytorch_model.bin", "model.pt")
_LIST_LIMIT = 8
_SHA256 = re.compile(r"[0-9a-f]{64}")


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or does not fit the model.  ``missing``,
    ``unexpected`` and ``mismatched`` hold the full key lists."""

    def __init__(self, message: str, missing=(), unexpected=(), mismatched=()):
        super().__init__(message)
        self.missing = list(missing)
        self.unexpected = list(unexpected)
        self.mismatched = list(mismatched)


@dataclass
class LoadReport:
    path: str
    loaded: int
    ignored: list[str] = field(default_factory=list)
    converted: int = 0

    def summary(self) -> str:
        text = f"loaded {self.loaded} tensors from {self.path}"
        if self.ignored:
            text += f"; ignored {len(self.ignored)} track_head tensors (track head unused)"
        if self.converted:
            text += (f"; converted {self.converted} relative_camera_head tensors of this project's earlier layout "
                     "to the published global_camera_head")
        return text


def resolve_checkpoint(path: str | os.PathLike) -> pathlib.Path:
    """The weights file ``path`` names: itself, or the first of FOLDER_WEIGHTS in a model folder.
    Raises CheckpointError when there is none."""
    p = pathlib.Path(path)
    if p.is_dir():
        for name in FOLDER_WEIGHTS:
            if (p / name).is_file():
                return p / name
        raise CheckpointError(f"checkpoint not found: folder {p} holds none of {', '.join(FOLDER_WEIGHTS)}")
    if not p.is_file():
        raise CheckpointError(f"checkpoint not found: {p}")
    return p


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The state dict stored at ``path`` (a file or a model folder), memory-mapped where the file
    format allows, so a 5 GB checkpoint costs no copy.  Raises CheckpointError when missing,
    unreadable or damaged."""
    p = resolve_checkpoint(path)
    if p.suffix == ".safetensors":
        return _read_safetensors(p)
    try:
        try:
            obj = torch.load(p, map_location="cpu", weights_only=True, mmap=True)
        except RuntimeError as exc:  # legacy (non-zip) files cannot be memory-mapped
            if "mmap" not in str(exc):
                raise
            obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any failure to unpickle is the same user error
        raise CheckpointError(f"cannot read checkpoint {p}: {type(exc).__name__}: {_reason(exc)}") from exc
    _check_crc(p)
    for wrapper in ("model", "state_dict"):
        if isinstance(obj, dict) and isinstance(obj.get(wrapper), dict):
            obj = obj[wrapper]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"checkpoint {p} does not hold a state dict of tensors")
    return obj


def _read_safetensors(path: pathlib.Path) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        state = load_file(path)
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {type(exc).__name__}: {_reason(exc)}") from exc
    expected = _recorded_sha256(path)
    if expected is not None and _sha256(path) != expected:
        raise CheckpointError(f"checkpoint {path} is damaged: its SHA-256 differs from the one Hugging Face "
                              f"recorded ({expected[:12]}...); download it again")
    return state


def _recorded_sha256(path: pathlib.Path) -> str | None:
    """The SHA-256 Hugging Face recorded for ``path``, or None: the name of the cache blob it
    links to, or the etag in a ``--local-dir`` download's metadata file."""
    blob = path.resolve().name
    if _SHA256.fullmatch(blob):
        return blob
    meta = path.parent / ".cache" / "huggingface" / "download" / f"{path.name}.metadata"
    try:
        lines = meta.read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        return None
    etag = lines[1].strip().strip('"') if len(lines) > 1 else ""
    return etag if _SHA256.fullmatch(etag) else None


def _sha256(path: pathlib.Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 24):
            digest.update(block)
    return digest.hexdigest()


def _reason(exc: Exception) -> str:
    """One line of an exception's text; for torch's multi-paragraph weights_only refusal, the
    line after "WeightsUnpickler error:" (the actual reason)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()] or [repr(exc)]
    for i, line in enumerate(lines[:-1]):
        if line.endswith("WeightsUnpickler error:"):
            return f"not a plain tensor checkpoint ({lines[i + 1]})"
    return lines[0]


def _check_crc(path: pathlib.Path) -> None:
    """torch.load does not verify the CRC-32 of a zip checkpoint's entries: check them, so that
    damaged tensor bytes are an error rather than silently wrong weights (reads the file once)."""
    if not zipfile.is_zipfile(path):
        return  # legacy format: no checksums
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {type(exc).__name__}: {_reason(exc)}") from exc
    if bad is not None:
        raise CheckpointError(f"checkpoint {path} is damaged: entry {bad} fails its CRC-32 check")


def _listing(title: str, keys: list[str]) -> str:
    shown = ", ".join(keys[:_LIST_LIMIT])
    more = f", ... ({len(keys) - _LIST_LIMIT} more)" if len(keys) > _LIST_LIMIT else ""
    return f"{len(keys)} {title}: {shown}{more}"


def load_state_dict_strict(model: nn.Module, state: dict[str, torch.Tensor], source: str = "state dict") -> LoadReport:
    """Load ``state`` into ``model`` with strict=True and assign=True (parameters become the given
    tensors, so a meta-device model costs no second copy).  Converts a G3T state dict of the
    earlier layout; drops ``track_head.*`` keys the model does not have; raises CheckpointError
    listing missing, unexpected and mis-shaped keys."""
    from g3t_ros.model.convert import upgrade_relative_head

    kind = getattr(model, "kind", "")
    converted = 0
    if kind == "g3t":
        state, converted = upgrade_relative_head(state)
    expected = model.state_dict()
    ignored = sorted(k for k in state if k.startswith(IGNORED_PREFIXES) and k not in expected)
    state = {k: v for k, v in state.items() if k not in set(ignored)}
    missing = sorted(k for k in expected if k not in state)
    unexpected = sorted(k for k in state if k not in expected)
    mismatched = sorted(f"{k} {tuple(state[k].shape)} != {tuple(expected[k].shape)}"
                        for k in expected if k in state and state[k].shape != expected[k].shape)
    if missing or unexpected or mismatched:
        parts = [_listing(t, ks) for t, ks in (("missing keys", missing), ("unexpected keys", unexpected),
                                               ("shape mismatches", mismatched)) if ks]
        hint = ""
        if kind == "g3t" and any(k.startswith("camera_head.") for k in unexpected):
            hint = " (this looks like a VGGT checkpoint: make a G3T one with `g3t convert-vggt`)"
        elif kind == "vggt" and any(k.startswith("local_camera_head.") for k in unexpected):
            hint = " (this looks like a G3T checkpoint: use the g3t backend)"
        raise CheckpointError(f"{source} does not fit the {kind or type(model).__name__} model{hint}: "
                              + "; ".join(parts), missing, unexpected, mismatched)
    model.load_state_dict(state, strict=True, assign=True)
    return LoadReport(path=source, loaded=len(state), ignored=ignored, converted=converted)


def load_checkpoint(model: nn.Module, path: str | os.PathLike) -> LoadReport:
    """``read_state_dict`` of the weights file ``path`` names, then ``load_state_dict_strict``."""
    weights = resolve_checkpoint(path)
    return load_state_dict_strict(model, read_state_dict(weights), source=str(weights))
