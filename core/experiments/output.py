"""The experiments' results as a text table (paper Table 1), JSON and plots."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from granrom.core.experiments.common import ExperimentResult


def _cpu(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def table(results: list[ExperimentResult]) -> str:
    """Paper-Table-1-style text table; the speed-up in wall time and, beside it, in process CPU
    time (where the run recorded it: the fairer one on a shared machine or with a reused
    resolved run)."""
    head = f"{'experiment':16s} {'mode':9s} {'N':>7s} {'t_res/t_real':>12s} {'t_red/t_real':>12s} " \
           f"{'speed-up':>9s} {'(CPU)':>7s} {'reduction':>9s} {'accuracy':>9s}  error measure"
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(f"{r.name:16s} {r.mode:9s} {r.n_particles:7d} {r.t_res / r.t_real:12.3g} "
                     f"{r.t_red / r.t_real:12.3g} {r.speedup:9.3g} {_cpu(r.speedup_cpu):>7s} {r.reduction:9.3g} "
                     f"{100 * r.accuracy:8.1f}%  "
                     f"{r.error_measure}")
    return "\n".join(lines)


def write_json(path: str | Path, results: list[ExperimentResult], extra: dict | None = None) -> Path:
    """``{"experiments": [row...], ...}`` (see :meth:`ExperimentResult.row`), written atomically
    (a reader, or an interrupt, sees the old file or the whole new one)."""
    from granrom.core.fileio import atomic_path

    path = Path(path)
    doc = {"experiments": [r.row() for r in results], **(extra or {})}
    text = json.dumps(doc, indent=2, default=float)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def plot(results: list[ExperimentResult], out_dir: str | Path) -> list[Path]:
    """Error-over-time (and blade force) plots, one PNG per experiment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granrom.core.plotting import save_figure

    out = []
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    for r in results:
        if r.name == "blade-paper":
            from granrom.core.experiments.paper_size import plot_blade_paper

            out.append(plot_blade_paper(r.series, d / f"{r.name}.png",
                                        dt_red=float(r.settings.get("dt_red", 1 / 60))))
            continue
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
        s = r.series
        for key in ("E_v", "E_v_weighted", "E_T", "E_h", "E_h_floor"):
            if s.get(key):
                axes[0].plot(s["t"][: len(s[key])], s[key], ":" if key == "E_h_floor" else "-",
                             label="E_h, resolved twin" if key == "E_h_floor" else key)
        axes[0].set_xlabel("t (s)")
        axes[0].set_ylabel("error")
        pos = [v for key in ("E_v", "E_v_weighted", "E_T", "E_h", "E_h_floor") for v in (s.get(key) or [])
               if v is not None and np.isfinite(v) and v > 0]
        if pos and max(pos) > 100 * min(pos):
            axes[0].set_yscale("log")  # a relative error that diverges as the hopper empties
        axes[0].legend()
        axes[0].set_title(f"{r.name} ({r.mode})")
        if s.get("exit_pairs"):
            ep = np.asarray(s["exit_pairs"])
            axes[1].plot(ep[:, 0], ep[:, 1], ".", ms=2)
            m = float(ep.max()) if ep.size else 1.0
            axes[1].plot([0, m], [0, m], "-", color="orange")
            axes[1].set_xlabel("resolved exit time (s)")
            axes[1].set_ylabel("reduced exit time (s)")
        elif s.get("force_resolved"):
            fr = np.asarray(s["force_resolved"])
            axes[1].plot(s["t"], fr[:, 0], "--", label="fx resolved")
            axes[1].plot(s["t"], fr[:, 2], "--", label="fz resolved")
            if s.get("force_resolved_quasi_static"):
                fq = np.asarray(s["force_resolved_quasi_static"])
                axes[1].plot(s["t"], fq[:, 0], ":", color="k", lw=1, label="fx resolved, no m a")
            fp = [x for x in s.get("force_model_on_resolved", []) if x is not None]
            if fp:
                fp = np.asarray(fp)
                axes[1].plot(s["t"][: len(fp)], fp[:, 0], label="fx model")
                axes[1].plot(s["t"][: len(fp)], fp[:, -1], label="fz model")
            axes[1].set_xlabel("t (s)")
            axes[1].set_ylabel("force (N)")
            axes[1].legend()
        elif s.get("N_A"):
            axes[1].plot(s["N_A"], label="N_A")
            axes[1].plot(s["N"], label="N")
            axes[1].set_xlabel("reduced step")
            axes[1].legend()
        out.append(save_figure(fig, d / f"{r.name}.png", dpi=100))
    return out


def plot_sweep(points: list[dict], path: str | Path) -> Path:
    """Speed-up (log x) against accuracy, one marker per ``bench rom --sweep`` point (its
    ``setting`` as the label, one colour per experiment name). Writes a PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granrom.core.plotting import save_figure

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    names = sorted({p.get("name", "") for p in points})
    for i, name in enumerate(names):
        pts = [p for p in points if p.get("name", "") == name and p.get("speedup") and p.get("accuracy") is not None]
        ax.plot([p["speedup"] for p in pts], [100 * p["accuracy"] for p in pts], "o", color=f"C{i}", label=name)
        for p in pts:
            ax.annotate(p["setting"].replace(f"{name} ", ""), (p["speedup"], 100 * p["accuracy"]), fontsize=7,
                        xytext=(4, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel("speed-up t_res / t_red")
    ax.set_ylabel("accuracy (%)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("bench rom --sweep: speed against error")
    return save_figure(fig, path)

