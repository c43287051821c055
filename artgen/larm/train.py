"""`artgen larm train`: LARM training on artgen shards, one process or torchrun DDP.

AdamW (weight decay on matrices, not on norms and gains), linear warmup then cosine
decay, gradient clipping, bf16 autocast on CUDA. A run folder holds::

    run.json             config, device, world size, parameters, perceptual network
    metrics.jsonl        one line every `log.every` steps (loss terms, PSNR, lr, speed)
    checkpoints/         step_XXXXXXXX.pt: model, optimizer, scheduler, step, data
                         position (epoch, samples consumed), RNG states; atomic
    samples/             step_XXXXXXXX.png: target views, truth above prediction
    tb/                  TensorBoard events, when tensorboard is installed

Starting again in the same folder resumes from the latest checkpoint: the next step
sees the same batch and computes the same loss as the uninterrupted run would (with
``data.workers = 0``; with DataLoader workers the rest of the epoch is the same samples:
none again, none left out).
"""
from __future__ import annotations

import json
import logging
import math
import os
import random
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from artgen.errors import DataError, UsageError
from artgen.files import append_jsonl, read_jsonl
from artgen.larm import checkpoint
from artgen.larm.batch import input_count, prepare
from artgen.larm.config import TrainConfig
from artgen.larm.grid import sample_grid
from artgen.larm.losses import larm_loss, view_psnr
from artgen.larm.model import LARM
from artgen.larm.perceptual import Perceptual
from artgen.shards.loader import LarmShards

log = logging.getLogger(__name__)


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on matrices; none on norms and gains (1-D tensors)."""
    decay = [p for p in model.parameters() if p.requires_grad and p.ndim >= 2]
    rest = [p for p in model.parameters() if p.requires_grad and p.ndim < 2]
    return [{"params": decay, "weight_decay": weight_decay},
            {"params": rest, "weight_decay": 0.0}]


def warmup_cosine(warmup: int, steps: int, min_ratio: float):
    """lr factor at step s: linear warmup over `warmup` steps, then cosine to min_ratio."""
    def factor(s: int) -> float:
        if s < warmup:
            return (s + 1) / warmup
        t = min(1.0, (s - warmup) / max(1, steps - warmup))
        return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * t))
    return factor


def _distributed() -> tuple[int, int]:
    """Join the torchrun process group when WORLD_SIZE > 1; (rank, world size)."""
    world = int(os.environ.get("WORLD_SIZE", 1))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _rng_state() -> dict:
    """Every generator's state as tensors and plain values (checkpoints hold no pickled
    objects)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)),
                       "pos": int(pos), "has_gauss": int(has_gauss), "gauss": float(gauss)},
             "python": {"state": list(random.getstate()[1]),
                        "gauss_next": random.getstate()[2]}}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"],
                         n["has_gauss"], n["gauss"]))
    random.setstate((3, tuple(state["python"]["state"]), state["python"]["gauss_next"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class Trainer:
    """One training run in `out` (resumed when it has checkpoints)."""

    def __init__(self, config: TrainConfig, out: str | Path, init_from: str | None = None,
                 device: str | None = None):
        self.config, self.out = config, Path(out)
        self.rank, self.world = _distributed()
        if device is None:
            local = int(os.environ.get("LOCAL_RANK", 0))
            device = f"cuda:{local}" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)
        torch.manual_seed(config.seed)
        self.model = LARM(config.model).to(self.device)
        self.optimizer = torch.optim.AdamW(
            param_groups(self.model, config.optim.weight_decay), lr=config.optim.lr,
            betas=tuple(config.optim.betas), fused=self.device.type == "cuda")
        o = config.optim
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, warmup_cosine(o.warmup_steps, o.steps, o.min_lr_ratio))
        self.perceptual = (Perceptual(config.loss.vgg_weights or None,
                                      config.loss.perceptual_net).to(self.device)
                           if config.loss.perceptual > 0 else None)
        d = config.data
        self.dataset = LarmShards(d.build, d.split, d.inputs, d.targets, d.size,
                                  seed=config.seed, rank=self.rank, world_size=self.world,
                                  mode=d.mode, keys=d.keys or None,
                                  shuffle_buffer=d.shuffle_buffer, balance=d.balance,
                                  rgb=d.rgb, targets_from=d.targets_from)
        self.n_inputs = input_count(d.mode, d.inputs)
        self.step, self.epoch, self.consumed = 0, 0, 0
        self.ckpt_dir = self.out / "checkpoints"
        existing = checkpoint.checkpoints(self.ckpt_dir)
        if existing:
            self._resume(existing)
        elif init_from:
            state = checkpoint.load(init_from, "cpu")
            grown = checkpoint.grow(self.model, state["model"], init_from)
            log.info("initialised from %s (grown: %s)", init_from, ", ".join(grown) or "none")
        self.ddp = (torch.nn.parallel.DistributedDataParallel(
            self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)
            if self.world > 1 else self.model)
        self.writer = None
        if self.rank == 0:
            self._start_log(init_from)

    # -- bookkeeping ---------------------------------------------------------------
    def _resume(self, paths: list[Path]) -> None:
        """Continue from the newest checkpoint that loads and checks out; a corrupt
        newer one is skipped, saying so."""
        for path in reversed(paths):
            try:
                state = checkpoint.load(path, "cpu")
                break
            except DataError as exc:
                log.warning("%s; resuming from the checkpoint before it", exc)
        else:
            raise DataError(f"{self.ckpt_dir}: none of the {len(paths)} checkpoints can "
                            "be resumed from (see the warnings above)")
        if state["config"]["model"] != self.config.model.record():
            raise UsageError(f"{path}: trained with another model config than "
                             f"{self.config.path or 'this one'}; use a new run folder")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step = state["step"]
        self.epoch, self.consumed = state["data"]["epoch"], state["data"]["consumed"]
        _set_rng_state(state["rng"])
        log.info("resumed %s at step %d", path, self.step)

    def _start_log(self, init_from: str | None) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        metrics = self.out / "metrics.jsonl"
        kept = [r for r in read_jsonl(metrics) if r["step"] <= self.step]
        metrics.write_text("".join(json.dumps(r) + "\n" for r in kept))
        info = {"config": self.config.record(), "device": str(self.device),
                "world_size": self.world, "init_from": init_from,
                "parameters": sum(p.numel() for p in self.model.parameters()),
                "perceptual": self.perceptual.name if self.perceptual else None,
                "resumed_at": self.step}
        (self.out / "run.json").write_text(json.dumps(info, indent=2) + "\n")
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(str(self.out / "tb"), purge_step=self.step + 1)
        except ImportError:
            self.writer = None

    def save(self) -> Path:
        path = self.ckpt_dir / checkpoint.PATTERN.format(self.step)
        if self.rank == 0:
            checkpoint.save(path, {
                "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(), "step": self.step,
                "data": {"epoch": self.epoch, "consumed": self.consumed},
                "rng": _rng_state(), "config": self.config.record()})
            checkpoint.prune(self.ckpt_dir, self.config.log.keep_checkpoints)
        return path

    # -- data ----------------------------------------------------------------------
    def batches(self):
        """Batches forever, epoch after epoch, from the recorded data position."""
        d, o = self.config.data, self.config.optim
        while True:
            self.dataset.resume(self.epoch, self.consumed, batch_size=o.batch_size,
                                drop_last=True)
            loader = DataLoader(self.dataset, batch_size=o.batch_size, num_workers=d.workers,
                                drop_last=True, pin_memory=self.device.type == "cuda")
            got = False
            for batch in loader:
                got = True
                self.consumed += o.batch_size
                yield batch
            if not got and self.consumed == 0:
                raise DataError(f"{d.build}: split '{d.split}' gives no batch of "
                                 f"{o.batch_size} samples")
            self.epoch, self.consumed = self.epoch + 1, 0

    # -- steps ---------------------------------------------------------------------
    def forward(self, batch: dict, model=None):
        """(loss, terms, prediction, truth) for a loader batch."""
        inputs, targets, truth = prepare(batch, self.n_inputs, self.device)
        with torch.autocast("cuda", torch.bfloat16, enabled=self.device.type == "cuda"):
            pred = (model or self.ddp)(inputs, targets)
        perceptual = self.perceptual if self.step >= self.config.loss.perceptual_from \
            else None
        loss, terms = larm_loss(pred, truth, self.config.loss,
                                self.config.model.depth_range, perceptual)
        return loss, terms, pred, truth

    @torch.no_grad()
    def heldout_psnr(self, batch: dict) -> float:
        """Target-view PSNR (dB) of the current model on a batch."""
        self.model.eval()
        _, _, pred, truth = self.forward(batch, self.model)
        self.model.train()
        return view_psnr(pred["target"]["rgb"], truth["target"]["rgb"])

    def heldout_batches(self) -> list[dict]:
        """The first `log.eval_samples` samples of `log.eval_split` (fixed views), for
        the held-out PSNR logged every `log.eval_every` steps; [] without that split."""
        if not self.config.log.eval_every:
            return []
        d, c = self.config.data, self.config.log
        try:
            data = LarmShards(d.build, c.eval_split, d.inputs, d.targets, d.size,
                              shuffle=False, seed=self.config.seed, rank=0, world_size=1,
                              mode=d.mode, rgb=d.rgb, targets_from=d.targets_from)
        except DataError as exc:
            log.warning("no held-out PSNR: %s", exc)
            return []
        out = []
        for sample in data:
            out.append({k: (v[None] if torch.is_tensor(v) else [v]) for k, v in
                        sample.items() if k != "joint"})
            if len(out) == c.eval_samples:
                break
        return out

    def train_step(self, batch: dict) -> dict:
        self.model.train()
        loss, terms, pred, truth = self.forward(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(),
                                                   self.config.optim.grad_clip)
        lr = self.scheduler.get_last_lr()[0]
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        shown = view_psnr(pred["target"]["rgb"], truth["target"]["rgb"])
        values = torch.stack([loss.detach(), *[t.detach() for t in terms.values()],
                              torch.tensor(shown, device=loss.device)])
        if self.world > 1:
            dist.all_reduce(values)
            values /= self.world
        values = values.tolist()
        out = {"step": self.step, "loss": values[0],
               **dict(zip(terms, values[1:-1])), "psnr": values[-1],
               "grad_norm": float(grad_norm), "lr": lr, "epoch": self.epoch}
        if self.rank == 0 and self.config.log.samples_every and \
                self.step % self.config.log.samples_every == 0:
            path = self.out / "samples" / checkpoint.PATTERN.format(self.step)
            path.parent.mkdir(exist_ok=True)
            sample_grid(pred["target"], truth["target"]).save(path.with_suffix(".png"))
        return out

    def run(self, steps: int | None = None, progress: bool = False) -> list[dict]:
        """Train until `steps` (default: the config's) and return the logged records."""
        steps = steps or self.config.optim.steps
        c, records = self.config.log, []
        tokens = self.model.tokens(self.n_inputs, self.config.data.targets,
                                   self.config.data.size, self.config.data.size) \
            * self.config.optim.batch_size * self.world
        bar = None
        if progress and self.rank == 0:
            from tqdm import tqdm
            bar = tqdm(total=steps, initial=self.step, unit="step", dynamic_ncols=True)
        start, since = time.perf_counter(), self.step
        batches = self.batches()
        heldout = self.heldout_batches() if self.rank == 0 else []
        while self.step < steps:
            record = self.train_step(next(batches))
            if heldout and self.step % c.eval_every == 0:
                record["heldout_psnr"] = float(np.mean([self.heldout_psnr(b) for b in heldout]))
            if bar:
                bar.update(1)
                bar.set_postfix(loss=f"{record['loss']:.4f}", psnr=f"{record['psnr']:.2f}")
            if self.step % c.every == 0 or self.step == steps or "heldout_psnr" in record:
                elapsed = (time.perf_counter() - start) / (self.step - since)
                record.update(step_s=elapsed, tokens_s=tokens / elapsed,
                              samples_s=self.config.optim.batch_size * self.world / elapsed)
                records.append(record)
                if self.rank == 0:
                    append_jsonl(self.out / "metrics.jsonl", [record])
                    if self.writer:
                        for k, v in record.items():
                            if k != "step":
                                self.writer.add_scalar(k, v, self.step)
                start, since = time.perf_counter(), self.step
            if self.step % c.checkpoint_every == 0 or self.step == steps:
                self.save()
        if bar:
            bar.close()
        if self.writer:
            self.writer.close()
        return records
