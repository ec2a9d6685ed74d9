"""PNG plots people look at: training curves, sampled-feature overlays (and which mapping
images they show), trajectories, per-frame errors. All written atomically (temp file + rename), with
matplotlib's Agg backend."""
from __future__ import annotations


import numpy as np

from .atomic import atomic_path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> None:
    """Write a matplotlib figure as PNG atomically (temp file + rename)."""
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)


def training_curves(head_curves: list, attention_curve: list, path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(1, 3 if attention_curve else 2, figsize=(13 if attention_curve else 9, 3.5))
    for j, c in enumerate(head_curves):
        c = np.array(c)
        ax[0].plot(c[:, 0], c[:, 1], label=f"head {j}")
        ax[1].plot(c[:, 0], 100 * c[:, 2], label=f"head {j}")
    ax[0].set(title="head loss", xlabel="iteration", yscale="log")
    ax[1].set(title="batch predictions within 10 px (%)", xlabel="iteration")
    ax[0].legend()
    if attention_curve:
        ax[2].plot(attention_curve)
        ax[2].set(title="attention warm-up: mean cell loss", xlabel="iteration", yscale="log")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def overlay_frames(frames: list, config, quantiles=(0.2, 0.5, 0.9)) -> list:
    """The mapping images shown in the sampling overlay: among up to 30 spread over the
    sequence, those at these quantiles of edge density (a plain view, a typical one and a
    textured one; one image alone may be a plain wall, showing nothing)."""
    from .sampling import canny_pixels

    cand = frames[:: max(1, len(frames) // 30)]
    order = np.argsort([canny_pixels(f.grey, config.sampling).mean() for f in cand])
    picks = dict.fromkeys(int(order[min(len(order) - 1, int(q * len(order)))]) for q in quantiles)
    return [cand[i] for i in picks]


def sampling_overlays(pfs, encoder, attention, cfg, device, path) -> None:
    """The paper's figure (a)-(d): cells each strategy would sample, one row per mapping image
    (`pfs`: a prepared frame or a list of them)."""
    import torch

    from .attention import SpatialAttention
    from .buffer import encode
    from .encoder import feature_centres
    from .sampling import candidate_cells

    pfs = pfs if isinstance(pfs, (list, tuple)) else [pfs]
    plt = _plt()
    att = attention if attention is not None else SpatialAttention().to(device).eval()
    names = ["random", "attention", "edge", "attention_edge"]
    fig, axes = plt.subplots(len(pfs), 4, figsize=(18, 4 * len(pfs)), squeeze=False)
    for ax, pf in zip(axes, pfs):
        feats = encode(encoder, pf.grey, device)
        c, hf, wf = feats.shape
        with torch.no_grad():
            scores = att(feats[None])[0][0].cpu().numpy()
        centres = feature_centres(hf, wf).numpy()
        for a, (letter, name) in zip(ax, zip("abcd", names)):
            mask = candidate_cells(name, pf.grey, scores, hf, wf, cfg.sampling)
            if name == "random":  # ACE draws uniformly; show a random draw of the same size as (d)
                k = max(1, int(candidate_cells("attention_edge", pf.grey, scores, hf, wf, cfg.sampling).sum()))
                flat = np.zeros(mask.size, bool)
                flat[np.random.default_rng(0).choice(mask.size, min(k, mask.size), replace=False)] = True
                mask = flat.reshape(mask.shape)
            a.imshow(pf.grey, cmap="gray")
            pts = centres[mask]
            a.scatter(pts[:, 0], pts[:, 1], s=4, c="lime")
            a.set_title(f"({letter}) {name}: {mask.sum()} of {mask.size} cells"
                        + (" (untrained attention)" if attention is None and "attention" in name else ""))
            a.axis("off")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def trajectory(gt: np.ndarray, est: np.ndarray, ok: np.ndarray, path, title: str = "") -> None:
    """Top view (x-y) and side view (x-z) of ground-truth against estimated camera positions."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    for a, (i, j, lab) in zip(ax, [(0, 1, "top (x-y)"), (0, 2, "side (x-z)")]):
        a.plot(gt[:, i], gt[:, j], "-o", ms=3, color="black", label="ground truth")
        if ok.any():
            e = est[ok]
            a.plot(e[:, i], e[:, j], "o", ms=3, color="tab:red", label="estimate")
            for g, p in zip(gt[ok], e):
                a.plot([g[i], p[i]], [g[j], p[j]], color="tab:red", lw=0.5)
        a.set(title=lab, aspect="equal")
        a.legend()
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def per_frame_errors(names: list[str], rot_deg: np.ndarray, trans_m: np.ndarray, path,
                     bounds=((5.0, 5.0), (10.0, 5.0)), title: str = "") -> None:
    """Each frame's translation (cm) and rotation (deg) error as bars on a log scale, the
    accuracy bounds (cm, deg) as lines; a frame that was not localized is a grey bar at the
    top, marked "x"."""
    plt = _plt()
    n = len(names)
    fig, ax = plt.subplots(2, 1, figsize=(max(8, 0.22 * n), 5.5), sharex=True)
    x = np.arange(n)
    for a, vals, unit, k in ((ax[0], 100 * np.asarray(trans_m, float), "cm", 0),
                             (ax[1], np.asarray(rot_deg, float), "deg", 1)):
        ok = np.isfinite(vals)  # a frame not localized has an infinite (or NaN) error
        top = max(float(vals[ok].max()) if ok.any() else 1.0, max(b[k] for b in bounds)) * 3
        a.bar(x[ok], np.maximum(vals[ok], 1e-3), color="tab:blue")
        a.bar(x[~ok], top, color="lightgrey")
        for i in x[~ok]:
            a.text(i, top, "x", ha="center", va="bottom", fontsize=7)
        for b, style in zip(bounds, ("--", ":")):
            a.axhline(b[k], color="tab:red", ls=style, lw=1, label=f"{b[0]:g} cm / {b[1]:g} deg")
        a.set(yscale="log", ylabel=f"error ({unit})")
        a.legend(fontsize=7, loc="upper right")
    ax[1].set_xticks(x, names, rotation=90, fontsize=6)
    fig.suptitle(title or "per-frame errors (grey: not localized)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
