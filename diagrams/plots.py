"""Plots of a mission: trajectory from above coloured by gain, and quality per step."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_plots(out: Path, m, traj: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = m.scene
    fig, ax = plt.subplots(figsize=(7, 7))
    gt = scene.sample_surface(20_000, seed=0, crop=True)
    lo, hi = scene.evaluation_bounds()   # a room's floor and ceiling on the box would hide all
    gt = gt[(gt[:, 2] > lo[2] + 1e-3) & (gt[:, 2] < hi[2] - 1e-3)]
    ax.scatter(gt[:, 0], gt[:, 1], s=0.3, c="0.75", label="scene (ground truth)")
    sc = None
    for r in m.planner.results:
        if r.samples is not None and len(r.samples):
            sc = ax.scatter(r.samples[:, 0], r.samples[:, 1], c=r.sample_gains, cmap="viridis",
                            vmin=0, vmax=1, s=8, alpha=0.6)
        if len(r.path) > 1:
            ax.plot(r.path[:, 0], r.path[:, 1], color="tab:red", lw=0.8, alpha=0.6)
    if len(traj) > 1:
        ax.plot(traj[:, 1], traj[:, 2], color="tab:blue", lw=1.5, label="flown trajectory")
    for kf in m.stack.log.keyframes:
        p, z = kf.X_WC[:3, 3], kf.X_WC[:3, 2]
        ax.arrow(p[0], p[1], 0.4 * z[0], 0.4 * z[1], color="k", width=0.01, head_width=0.08)
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="normalised information gain of candidate views")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{scene.name} {m.scenario.method}: trajectory, candidate views, captured views")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "trajectory_top.png", dpi=120)
    plt.close(fig)

    per_step = [p for p in getattr(m, "per_step", []) if "error" not in p]
    if per_step:
        flight = [p for p in per_step if not p.get("after_final_training")]
        final = [p for p in per_step if p.get("after_final_training")]
        fig, ax1 = plt.subplots(figsize=(7, 4))
        if flight:
            ax1.errorbar([p["views"] for p in flight], [p["psnr"] for p in flight],
                         yerr=[p.get("psnr_sem") or 0 for p in flight], fmt="o-", color="tab:blue",
                         capsize=3, label="PSNR after a planning step (+- s.e.m.)")
        for p in final:
            ax1.errorbar([p["views"]], [p["psnr"]], yerr=[p.get("psnr_sem") or 0], fmt="*",
                         ms=12, color="tab:blue", capsize=3, label="after the final training")
        ax1.set_xlabel("views captured")
        n = per_step[-1].get("views_evaluated", "?")
        ax1.set_ylabel(f"test PSNR (dB, {n} views, pixel sample)", color="tab:blue")
        ax2 = ax1.twinx()
        ax2.plot([p["views"] for p in per_step], [p["completion_ratio"] for p in per_step], "s--",
                 color="tab:orange")
        ax2.set_ylabel("completion ratio", color="tab:orange")
        ax1.legend(loc="lower right", fontsize=8)
        ax1.set_title("reconstruction quality during the mission (test-view subset)")
        fig.tight_layout()
        fig.savefig(out / "quality_per_step.png", dpi=120)
        plt.close(fig)
