"""Training curves as a picture: loss, and target PSNR on training and held-out
samples, against step (from a run's metrics.jsonl)."""
from __future__ import annotations

from pathlib import Path

from artgen.files import read_jsonl


def plot_curves(runs: dict[str, str | Path], out: str | Path) -> Path:
    """One PNG of the runs' curves (`runs`: label -> run folder): loss on the left,
    train (dashed) and held-out (solid) target PSNR on the right."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 3.8))
    for (label, folder), colour in zip(runs.items(), plt.rcParams["axes.prop_cycle"]):
        rows = read_jsonl(Path(folder) / "metrics.jsonl")
        c = colour["color"]
        left.plot([r["step"] for r in rows], [r["loss"] for r in rows], color=c, label=label)
        right.plot([r["step"] for r in rows], [r["psnr"] for r in rows], "--", color=c,
                   alpha=0.6, label=f"{label}: train")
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
