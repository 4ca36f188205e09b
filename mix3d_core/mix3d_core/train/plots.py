"""Loss-curve PNG written next to each checkpoint (matplotlib, headless Agg backend)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen

_SKIP = {"step", "grad_norm", "data_wait_s", "step_s"}


def plot_loss_curve(history: list[dict], val_history: list[dict], path: str | Path) -> Path:
    """Left: train loss parts (total, action, each aux loss) and validation; right: the LRs."""
    fig, (ax, ax_lr) = plt.subplots(1, 2, figsize=(11, 4))
    steps = [r["step"] for r in history]
    names = sorted({k for r in history for k in r if k not in _SKIP and not k.startswith("lr_")})
    for name in names:
        pts = [(r["step"], r[name]) for r in history if name in r]
        ax.plot(*zip(*pts), label=f"train {name}", lw=1.5 if name == "total" else 1.0)
    for name in sorted({k for r in val_history for k in r if k != "step"}):
        pts = [(r["step"], r[name]) for r in val_history if name in r]
        ax.plot(*zip(*pts), "o--", label=name, ms=3)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if history and all(r.get("total", 1.0) > 0 for r in history):
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    if names or val_history:
        ax.legend(fontsize=7)
    for name in sorted({k for r in history for k in r if k.startswith("lr_")}):
        ax_lr.plot(steps, [r.get(name, float("nan")) for r in history], label=name)
    ax_lr.set_xlabel("step")
    ax_lr.set_ylabel("learning rate")
    ax_lr.grid(alpha=0.3)
    if history:
        ax_lr.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return Path(path)
