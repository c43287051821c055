"""Training curves as a picture: loss, and target PSNR on training and held-out
samples, against step (from a run's metrics.jsonl)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from artgen.files import read_jsonl


def running_mean(values: list[float], window: int) -> np.ndarray:
    """The mean of each value and the window - 1 before it (fewer at the start): one
    batch's loss and PSNR are noisy, their trend is what a reader looks for."""
    c = np.cumsum(np.concatenate([[0.0], np.asarray(values, float)]))
    n = np.arange(1, len(values) + 1)
    lo = np.maximum(n - window, 0)
    return (c[n] - c[lo]) / (n - lo)


def plot_curves(runs: dict[str, str | Path], out: str | Path) -> Path:
    """One PNG of the runs' curves (`runs`: label -> run folder): loss on the left,
    train (dashed) and held-out (solid) target PSNR on the right. Loss and train PSNR
    are running means over a twentieth of each run's log lines."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8))
    for (label, folder), colour in zip(runs.items(), plt.rcParams["axes.prop_cycle"]):
        rows = read_jsonl(Path(folder) / "metrics.jsonl")
        c, window = colour["color"], max(1, len(rows) // 20)
        steps = [r["step"] for r in rows]
        left.plot(steps, running_mean([r["loss"] for r in rows], window), color=c,
                  label=label)
        right.plot(steps, running_mean([r["psnr"] for r in rows], window), "--", color=c,
                   alpha=0.7, label=f"{label}: train")
        held = [r for r in rows if "heldout_psnr" in r]
        right.plot([r["step"] for r in held], [r["heldout_psnr"] for r in held], "-o",
                   color=c, markersize=3, label=f"{label}: held-out")
    left.set(xlabel="step", ylabel="loss", title="training loss", yscale="log")
    right.set(xlabel="step", ylabel="target PSNR (dB)", title="target PSNR")
    for ax in (left, right):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return Path(out)
