"""LARM training speed: step time, tokens/s and memory of the trainer's real step
(batch preparation, forward, the full loss with the perceptual term, backward,
clipping, AdamW) for the tiny config and the paper's.

    .venv/bin/python benchmarks/larm.py            # CPU: tiny at 64 px, paper at 256 px
    .venv/bin/python benchmarks/larm.py --quick    # tiny only

On a CUDA machine the paper config runs at 512 px with bf16 autocast as well, with
and without gradient checkpointing, full and shared target attention, and its peak
GPU memory is printed (benchmarks/gpu.sh runs this). Batches come from a small build of the demo recipe
(resized by the loader), prefetched so the figures are the model's, not the data's.
"""
from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from artgen.builder import Build  # noqa: E402
from artgen.builder.recipe import parse_recipe  # noqa: E402
from artgen.larm.config import parse_config  # noqa: E402
from artgen.larm.train import Trainer  # noqa: E402


def small_build(folder: Path) -> Path:
    table = tomllib.loads((REPO / "asset_specs" / "demo.toml").read_text())
    table["objects"]["specs"] = ["refrigerator", "storage_furniture"]
    table["variants"]["per_joint"] = 1
    table["plan"]["camera"] = {"width": 128, "height": 128}
    table["split"] = {"test_share": 0.0}
    Build(parse_recipe(table, "demo.toml"), folder).run(workers=2, progress=False)
    return folder


def measure(name: str, build: Path, size: int, steps: int, warmup: int,
            batch: int, device: str, **model) -> None:
    table = tomllib.loads((REPO / "configs" / f"{name}.toml").read_text())
    table["data"].update(build=str(build), size=size, workers=0)
    table["model"].update(model)
    table["optim"]["batch_size"] = batch
    table.setdefault("log", {}).update(samples_every=0)
    config = parse_config(table)
    with tempfile.TemporaryDirectory() as run:
        trainer = Trainer(config, run, device=device)
        data = next(trainer.batches())
        for _ in range(warmup):
            trainer.train_step(data)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        start = time.perf_counter()
        for _ in range(steps):
            trainer.train_step(data)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        step = (time.perf_counter() - start) / steps
    tokens = trainer.model.tokens(trainer.n_inputs, config.data.targets, size, size) * batch
    params = sum(p.numel() for p in trainer.model.parameters())
    memory = (f"peak GPU memory {torch.cuda.max_memory_allocated() / 2**30:.1f} GiB"
              if device.startswith("cuda") else
              f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.1f} GiB")
    print(f"{name:14s} {size:4d} px  batch {batch}  {params / 1e6:6.1f} M params  "
          f"{config.model.attention:6s} attention  "
          f"{'checkpointing' if config.model.checkpointing else 'no checkpointing'}  "
          f"{tokens:6d} tokens/step  "
          f"{step:8.3f} s/step  {tokens / step:9.0f} tokens/s  {memory}"
          f"  ({device}, {steps} steps after {warmup})", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="the tiny config only")
    args = parser.parse_args()
    cuda = torch.cuda.is_available()
    device = "cuda" if cuda else "cpu"
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, "
          f"device {torch.cuda.get_device_name() if cuda else 'cpu'}")
    with tempfile.TemporaryDirectory() as tmp:
        build = small_build(Path(tmp) / "build")
        measure("larm_tiny", build, 64, 20, 3, 1, device)
        if args.quick:
            return
        # the paper's model on a CPU: one step at 256 px takes minutes
        measure("larm_paper", build, 256, 1 if not cuda else 5, 0 if not cuda else 2, 1,
                device)
        if cuda:           # 512 px in bf16: checkpointing and attention side by side
            for attention in ("full", "shared"):
                for checkpointing in (False, True):
                    measure("larm_paper", build, 512, 5, 2, 1, device,
                            attention=attention, checkpointing=checkpointing)
            measure("larm_paper", build, 512, 5, 2, 4, device, checkpointing=True)


if __name__ == "__main__":
    main()
