"""Checkpoints: written atomically with a checksum, read without running code, the
latest good one of a run, a model from one, and the paper's stage change
(``--init-from``): a pretrained RGB-only model grown into the full one.

A checkpoint is data, never code: every file torch reads here is loaded with
``weights_only=True`` (tensors, numbers, strings, lists, dicts; no pickled objects), so
a crafted file cannot run anything. Each checkpoint stores the SHA-256 of its payload
(every tensor's bytes and every value, in a fixed order) and loading checks it: a
file with flipped bytes is refused instead of training on garbage.

Growing copies every tensor of the same shape, zero-extends tokenizer input columns
that the new model has and the old one lacks (the joint state q: with zero weights the
grown model computes exactly what the old one did), and initialises new head channels
from the RGB head's weights (depth from R, foreground from G, part from B). A model
with ``init = "official"`` keeps its own fresh init for those columns and rows instead,
as LARM's training code does at its stage change.
"""
from __future__ import annotations

import hashlib
import io
from pathlib import Path

import torch

from artgen.errors import DataError, storage_error
from artgen.files import write_bytes
from artgen.larm.config import ModelConfig, check_model
from artgen.larm.model import LARM

PATTERN = "step_{:08d}.pt"
FORMAT = "artgen-checkpoint-1"


class ChecksumError(DataError):
    """A checkpoint whose payload does not match its stored checksum."""


def payload_sha256(state) -> str:
    """SHA-256 over a checkpoint payload: tensors by dtype, shape and bytes, dicts by
    sorted key, lists in order, other values by repr."""
    h = hashlib.sha256()

    def walk(x) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous().reshape(-1)
            h.update(f"T{t.dtype}{tuple(x.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes())
        elif isinstance(x, dict):
            h.update(f"D{len(x)}".encode())
            for k in sorted(x, key=repr):
                walk(k)
                walk(x[k])
        elif isinstance(x, (list, tuple)):
            h.update(f"L{len(x)}".encode())
            for v in x:
                walk(v)
        else:
            h.update(f"V{x!r}".encode())

    walk(state)
    return h.hexdigest()


def read_torch_file(path: str | Path, what: str, device="cpu"):
    """What a torch file holds, loaded without running code (``weights_only``); a
    missing file or one that is not plain tensors and values is a DataError."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such {what} file")
    try:
        return torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises several kinds here
        raise DataError(f"{path}: not a {what} file artgen can load safely (tensors and "
                        f"plain values only): {_refusal(path, exc)}") from None


def _refusal(path: Path, exc: Exception) -> str:
    """Why torch's safe loader refused `path`, in artgen's words: the objects it would
    have had to build (named from the pickle's opcodes, nothing run; escaped), else
    the kind of failure. Never torch's advice to load it unsafely."""
    try:
        unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # noqa: BLE001 - not a torch file at all
        unsafe = []
    if unsafe:
        shown = ", ".join(ascii(g) for g in unsafe[:3]) + (", ..." if len(unsafe) > 3 else "")
        return f"it holds objects of {shown}, which artgen never unpickles"
    return f"it does not read as a torch file ({type(exc).__name__})"


def save(path: Path, state: dict) -> None:
    """Write `state` with its checksum, atomically: a crash leaves the old file."""
    buffer = io.BytesIO()       # serialized first: torch's writer hides a full disk's errno
    torch.save({"format": FORMAT, "sha256": payload_sha256(state), "state": state}, buffer)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(path, buffer.getbuffer())
    except OSError as exc:
        full = storage_error(exc, path.parent)
        if full is None:
            raise
        raise full from exc


def checkpoints(folder: Path) -> list[Path]:
    """A run's checkpoints, oldest first."""
    return sorted(Path(folder).glob("step_*.pt"))


def prune(folder: Path, keep: int) -> None:
    for old in checkpoints(folder)[:-keep]:
        old.unlink()


def load(path: str | Path, device="cpu") -> dict:
    """The state saved by :func:`save`, its checksum checked."""
    data = read_torch_file(path, "checkpoint", device)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise DataError(f"{path}: not an artgen checkpoint (no '{FORMAT}' record)")
    if not isinstance(data.get("state"), dict):
        raise DataError(f"{path}: an artgen checkpoint record without its state")
    if payload_sha256(data["state"]) != data.get("sha256"):
        raise ChecksumError(f"{path}: the payload does not match its checksum; the file "
                            "is corrupt")
    return data["state"]


def model_config(state: dict, path: str = "<checkpoint>") -> ModelConfig:
    """The model config a checkpoint records (the trainer's own record), checked."""
    record = state.get("config", {}).get("model") if isinstance(state.get("config"),
                                                                 dict) else None
    if not isinstance(record, dict):
        raise DataError(f"{path}: the checkpoint records no model config")
    try:
        config = ModelConfig(**record)
    except TypeError as exc:
        raise DataError(f"{path}: its model config is not this artgen's ({exc})") from None
    check_model(config, path)
    return config


def load_model(path: str | Path, device="cpu") -> tuple[LARM, dict]:
    """(model in eval mode, the checkpoint's state) of a checkpoint file; a DataError
    when its weights are missing or do not fit the model its config describes."""
    state = load(path, device)
    model = LARM(model_config(state, str(path))).to(device)
    if not isinstance(state.get("model"), dict):
        raise DataError(f"{path}: the checkpoint holds no model weights")
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = first[1].strip() if len(first) > 1 else first[0] if first else ""
        raise DataError(f"{path}: its weights do not fit the model its config describes "
                        f"({detail})") from None
    return model.eval(), state


def grow(model: LARM, old: dict, path: str = "<checkpoint>") -> list[str]:
    """Load the state dict `old` of a smaller model into `model` as the module
    docstring says; returns the names of the tensors that were grown."""
    new = model.state_dict()
    unknown = sorted(set(old) - set(new))
    if unknown:
        raise DataError(f"{path}: tensors the model does not have: {unknown[:5]}")
    grown = []
    p2 = model.config.patch ** 2
    fresh = model.config.init == "official"      # new columns and rows keep their init
    for name, target in new.items():
        if name not in old:
            raise DataError(f"{path}: no tensor {name}")
        src = old[name]
        if src.shape == target.shape:
            target.copy_(src)
        elif name.endswith("tokenizer.weight") and src.shape[0] == target.shape[0] \
                and src.shape[1] < target.shape[1]:
            if not fresh:
                target.zero_()
            target[:, :src.shape[1]] = src
            grown.append(name)
        elif name == "head.weight" and src.shape == (3 * p2, target.shape[1]):
            target[:3 * p2] = src
            if not fresh:
                target[3 * p2:] = src        # depth <- R, fg <- G, part <- B
            grown.append(name)
        else:
            raise DataError(f"{path}: {name} has shape {tuple(src.shape)}, the model "
                             f"{tuple(target.shape)}, and cannot be grown into it")
    return grown
