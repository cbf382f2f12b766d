"""Training report: the penalty-sweep figure (like the paper's Fig. 5 and 11) and a markdown page.

:func:`write_report` writes ``<out>/sweep.png`` and ``<out>/report.md`` for a
:class:`granrom.core.rom.train.TrainResult`. Matplotlib runs on the Agg backend (no display).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_sweep", "write_report"]


def plot_sweep(result: Any, path: str | Path) -> Path:
    """PNG of R^2 (train, test) and the test errors against the ridge penalty.

    Top row: velocity R^2 (left) and the test velocity error E_v (right). Bottom row (force
    model): force R^2 and the relative RMS test error per force component. The exported alpha is
    marked with a dashed line.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    vs, fs = result.velocity_sweep, result.force_sweep
    rows = 2 if fs is not None else 1
    fig, ax = plt.subplots(rows, 2, figsize=(10, 3.6 * rows), squeeze=False)
    a = vs.alphas
    ax[0, 0].semilogx(a, vs.train_r2, "o-", label="train")
    ax[0, 0].semilogx(a, vs.test_r2, "s-", label="test")
    ax[0, 0].set(xlabel=r"ridge penalty $\lambda$", ylabel=r"$R^2$ (velocity)", title="velocity: score")
    ax[0, 1].semilogx(a, vs.metrics.get("test_velocity_error", np.full(a.size, np.nan)), "s-", color="C1")
    ax[0, 1].set(xlabel=r"ridge penalty $\lambda$", ylabel=r"$\mathcal{E}_v$ (test)",
                 title=f"velocity error, v0 = {result.model.v0:g} m/s")
    for axis in ax[0]:
        axis.axvline(result.model.velocity.alpha, ls="--", color="0.5", lw=1)
        axis.grid(True, which="both", alpha=0.3)
    ax[0, 0].legend()
    if fs is not None:
        ax[1, 0].semilogx(fs.alphas, fs.train_r2, "o-", label="train")
        ax[1, 0].semilogx(fs.alphas, fs.test_r2, "s-", label="test")
        ax[1, 0].set(xlabel=r"ridge penalty $\lambda$", ylabel=r"$R^2$ (force)", title="force: score")
        ax[1, 0].legend()
        rel = fs.relative_error()
        for c, name in enumerate(result.model.force_names):
            ax[1, 1].loglog(fs.alphas, rel[:, c], "s-", label=name)
        ax[1, 1].set(xlabel=r"ridge penalty $\lambda$", ylabel="relative RMS error (test)",
                     title="force error per component")
        ax[1, 1].legend()
        for axis in ax[1]:
            axis.axvline(result.model.force.alpha, ls="--", color="0.5", lw=1)
            axis.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"{result.model.scene}: ridge penalty sweep "
                 f"({result.model.provenance.get('n_train_samples')} train / "
                 f"{result.model.provenance.get('n_test_samples')} test samples, split by run)")
    from granrom.core.plotting import save_figure

    return save_figure(fig, path, dpi=110)


def write_report(result: Any, out_dir: str | Path, model_path: str | Path | None = None,
                 command: str | None = None) -> Path:
    """Write ``sweep.png`` and ``report.md`` into ``out_dir``; returns the markdown path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    png = plot_sweep(result, out / "sweep.png")
    m = result.model
    v = m.velocity.scores
    vs = result.velocity_sweep
    pv = m.provenance
    res = " (residual)" if pv.get("prior_model") else ""
    lines = [f"# Ridge model report: {m.scene}", ""]
    if command:
        lines += ["```", command, "```", ""]
    if model_path:
        lines += [f"Model file: `{model_path}` (schema {m.schema_version})", ""]
    lines += [
        f"- samples: {pv.get('n_samples')} from {pv.get('n_runs')} runs; split by run "
        f"(seed {pv.get('split_seed')}): {pv.get('n_train_samples')} train / {pv.get('n_test_samples')} test samples, "
        f"{len(result.train_runs)} / {len(result.test_runs)} runs",
        f"- grid: {m.grid.shape} voxels over {m.grid.extent} m ({m.grid.frame}); controls "
        f"{', '.join(f'{n} [{u}]' for n, u in zip(m.control_names, m.control_units))}; constant entry: "
        f"{m.add_constant}; occupancy threshold {m.occupancy_threshold:g} kg/m^3",
        f"- training envelope: " + ", ".join(f"{n} in [{lo:.4g}, {hi:.4g}]" for n, lo, hi in
                                             zip(m.control_names, m.envelope.control_min, m.envelope.control_max))
        + f"; occupied voxels per sample {m.envelope.occupied_min:.0f}..{m.envelope.occupied_max:.0f} "
          f"(mean {m.envelope.occupied_mean:.0f})",
        f"- E_v: paper eq. 12, unweighted, V_B = occupied voxels of each test sample, mean over test "
        f"samples; v0 = {m.v0:g} m/s ({pv.get('v0_source')})",
        "- R^2: sklearn r2_score, variance-weighted over all outputs (uniform average in brackets)",
        f"- dataset hash: `{pv.get('dataset_hash')}`; granrom {pv.get('granrom_version')}, sklearn "
        f"{pv.get('sklearn_version')}, numpy {pv.get('numpy_version')}; {pv.get('created')}",
        "",
        "## Velocity model",
        "",
        *([f"The penalty sweeps below fit the residual of the prior model `{pv.get('prior_model')}` "
           "(`--prior`): their R^2 and relative errors are of `y - prior(x)`; the exported scores are "
           "of the sum.", ""] if pv.get("prior_model") else []),
        f"| alpha | train R^2{res} | test R^2{res} | test E_v |",
        "|---:|---:|---:|---:|",
    ]
    ev = vs.metrics.get("test_velocity_error", np.full(vs.alphas.size, np.nan))
    for i, a in enumerate(vs.alphas):
        mark = " **(exported)**" if np.isclose(a, m.velocity.alpha) else ""
        lines.append(f"| {a:.3g}{mark} | {vs.train_r2[i]:.4f} ({vs.train_r2_uniform[i]:.3f}) | "
                     f"{vs.test_r2[i]:.4f} ({vs.test_r2_uniform[i]:.3f}) | {ev[i]:.4f} |")
    lines += ["", f"Exported alpha = {m.velocity.alpha:g} (best test R^2), refitted with sklearn "
                  f"`Pipeline(OccupancyControlFeatures, Ridge)`: train R^2 {v['train_r2']:.4f}, test R^2 "
                  f"{v['test_r2']:.4f}, test E_v {v['test_velocity_error']:.4f}."]
    if m.velocity.rank is not None:
        lines.append(f"Low-rank form: rank {m.velocity.rank} (test R^2 {v['lowrank_test_r2']:.4f}, "
                     f"E_v {v['lowrank_test_velocity_error']:.4f}); full coefficients "
                     f"{'stored' if m.velocity.coef is not None else 'not stored (compact file)'}.")
    if m.force is not None:
        fs = result.force_sweep
        f = m.force.scores
        rel = fs.relative_error()
        head = " | ".join(f"rel. err {n}{res}" for n in m.force_names)
        lines += ["", "## Force model", "", f"| alpha | train R^2{res} | test R^2{res} | {head} |",
                  "|---:|---:|---:|" + "---:|" * len(m.force_names)]
        for i, a in enumerate(fs.alphas):
            mark = " **(exported)**" if np.isclose(a, m.force.alpha) else ""
            lines.append(f"| {a:.3g}{mark} | {fs.train_r2[i]:.4f} | {fs.test_r2[i]:.4f} | "
                         + " | ".join(f"{x:.4f}" for x in rel[i]) + " |")
        lines += ["", f"Exported force alpha = {m.force.alpha:g}: train R^2 {f['train_r2']:.4f}, test R^2 "
                      f"{f['test_r2']:.4f}; per component test R^2 "
                      + ", ".join(f"{n} {x:.4f}" for n, x in zip(m.force_names, f["test_r2_per_component"]))
                      + "; relative RMS test error "
                      + ", ".join(f"{n} {x:.4f}" for n, x in zip(m.force_names,
                                                                f["test_relative_error_per_component"])) + "."]
    lines += ["", "## Timings", "", "| step | s |", "|---|---:|"]
    lines += [f"| {k} | {t:.2f} |" for k, t in result.timings.items()]
    if result.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in result.notes]
    lines += ["", f"![penalty sweep]({png.name})", ""]
    md = out / "report.md"
    md.write_text("\n".join(lines))
    return md
