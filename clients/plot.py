"""Render a recording (``granrom client drive --out rec.h5``) to PNG, and MP4 when ffmpeg exists.

One figure per frame: the x-z slice at the middle y of the velocity field (arrows, coloured by
speed) over the density, the surface height (mean over y), and the blade force trace up to that
tick (when the recording has one). matplotlib with the Agg backend (no display needed).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from granrom.clients.recorder import read_recording


def _axes_of(rec: dict, i: int):
    v = rec["outputs"]["velocity"]
    o, s = v["origin"][i], v["spacing"][i]
    nx, _, nz, _ = v["data"].shape[1:]
    xc = o[0] + (np.arange(nx) + 0.5) * s[0]
    zc = o[2] + (np.arange(nz) + 0.5) * s[2]
    return xc, zc, o, s


def _draw(fig, rec: dict, i: int) -> None:
    out = rec["outputs"]
    v = out["velocity"]
    fig.clear()
    has_force = "blade_force" in out and len(out["blade_force"]["data"]) > 0
    axes = fig.subplots(2 if has_force else 1, 1, squeeze=False,
                        gridspec_kw={"height_ratios": [3, 1]} if has_force else None)[:, 0]
    ax = axes[0]
    vel = v["data"][i]
    xc, zc, o, s = _axes_of(rec, i)
    jy = vel.shape[1] // 2
    u, w = vel[:, jy, :, 0], vel[:, jy, :, 2]
    speed = np.hypot(u, w)
    X, Z = np.meshgrid(xc, zc, indexing="ij")
    if "density" in out and i < len(out["density"]["data"]):
        rho = out["density"]["data"][i][:, jy, :]
        if (rho > 0).any():  # arrows only where there is material
            u, w, speed = (np.where(rho > 0, a, np.nan) for a in (u, w, speed))
        ax.pcolormesh(o[0] + np.arange(len(xc) + 1) * s[0], o[2] + np.arange(len(zc) + 1) * s[2], rho.T,
                      cmap="Greys", shading="flat", alpha=0.5)
    q = ax.quiver(X, Z, u, w, speed, cmap="viridis", angles="xy")
    fig.colorbar(q, ax=ax, label="speed (m/s)")
    if "surface" in out and i < len(out["surface"]["data"]):
        surf = out["surface"]["data"][i]
        ax.step(xc, surf.mean(axis=1), where="mid", color="tab:red", label="surface")
        ax.legend(loc="upper right")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(f"tick {int(v['tick'][i])}, t = {float(v['sim_time'][i]):.2f} s")
    if has_force:
        f = out["blade_force"]
        t = f["sim_time"]
        upto = t <= float(v["sim_time"][i]) + 1e-9
        for k, name in enumerate(("fx", "fy", "fz")[: f["data"].shape[1]]):
            axes[1].plot(t[upto], f["data"][upto, k], label=name)
        axes[1].set_xlim(float(t.min()), float(t.max()) if t.max() > t.min() else float(t.min()) + 1)
        axes[1].set_xlabel("t (s)")
        axes[1].set_ylabel("blade force (N)")
        axes[1].legend(loc="upper right", fontsize="small")


def render(path: str | Path, out_dir: str | Path | None = None, *, every: int = 1, max_frames: int = 200,
           video: bool = True, fps: float = 10.0) -> dict:
    """Write PNGs (``frame_000000.png``..., at most ``max_frames``, every ``every``-th frame) and
    ``recording.mp4`` if ffmpeg is on PATH; returns ``{"pngs": [...], "mp4": path or None, "reason": ...}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = read_recording(path)
    if "velocity" not in rec["outputs"] or len(rec["outputs"]["velocity"]["data"]) == 0:
        raise ValueError(f"{path}: the recording has no velocity frames")
    if every < 1 or max_frames < 1:
        raise ValueError("every and max_frames must be >= 1")
    n = len(rec["outputs"]["velocity"]["data"])
    idx = list(range(0, n, every))
    if len(idx) > max_frames:
        idx = list(np.linspace(0, n - 1, max_frames).round().astype(int))
    d = Path(out_dir) if out_dir is not None else Path(path).with_suffix("")
    d.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(8, 6), dpi=80)
    pngs = []
    for i in idx:
        _draw(fig, rec, i)
        p = d / f"frame_{i:06d}.png"
        fig.savefig(p)
        pngs.append(str(p))
    res = {"pngs": pngs, "mp4": None, "reason": None}
    if video:
        if shutil.which("ffmpeg") is None:
            res["reason"] = "ffmpeg not found on PATH: no MP4 written"
        else:
            from matplotlib.animation import FFMpegWriter

            mp4 = d / "recording.mp4"
            w = FFMpegWriter(fps=fps)
            with w.saving(fig, str(mp4), dpi=80):
                for i in idx:
                    _draw(fig, rec, i)
                    w.grab_frame()
            res["mp4"] = str(mp4)
    plt.close(fig)
    return res
