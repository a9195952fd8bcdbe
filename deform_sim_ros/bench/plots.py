"""Figures (matplotlib, Agg): error against cost with Pareto fronts; stable dt against stiffness."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

COLORS = {"forward_euler": "tab:red", "symplectic_euler": "tab:blue", "rk4": "tab:green", "implicit_euler": "tab:purple"}
MARKERS = {"forward_euler": "v", "symplectic_euler": "o", "rk4": "s", "implicit_euler": "D"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def pareto_plot(rows: list[dict], path: Path, title: str = "") -> Path:
    """One panel per case group (body × probe): error vs CPU µs per simulated second, Pareto front."""
    from .sweep import pareto

    plt = _plt()
    ok = [r for r in rows if r.get("status") == "ok" and r.get("error", 0) > 0 and math.isfinite(r.get("error", math.nan))]
    groups = []
    for r in ok:
        g = (r["case"], r["probe"])
        if g not in groups:
            groups.append(g)
    ncol = min(4, max(1, len(groups)))
    nrow = int(math.ceil(len(groups) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.3 * ncol, 2.8 * nrow), squeeze=False)
    for ax, g in zip(axes.flat, groups):
        pts = [r for r in ok if (r["case"], r["probe"]) == g]
        for m in COLORS:
            pm = sorted([r for r in pts if r["method"] == m], key=lambda r: r["dt"])
            if pm:
                ax.loglog([r["cost_us_per_sim_s"] for r in pm], [r["error"] for r in pm], marker=MARKERS[m],
                          color=COLORS[m], lw=0.8, ms=4, label=m.replace("_", " "))
        xy = [(r["cost_us_per_sim_s"], r["error"]) for r in pts]
        fr = pareto(xy)
        ax.loglog([xy[i][0] for i in fr], [xy[i][1] for i in fr], color="k", lw=2.0, alpha=0.35, label="Pareto front")
        for i in fr:
            ax.annotate(f"{pts[i]['dt'] * 1e3:g}", xy[i], fontsize=6, xytext=(2, 2), textcoords="offset points")
        ax.set_title(f"{g[0]}{' + probe' if g[1] else ''}", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes.flat[len(groups):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("CPU µs per simulated s", fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("relative RMS error", fontsize=7)
    h, l = axes.flat[0].get_legend_handles_labels()
    fig.legend(h, l, loc="lower center", ncol=5, fontsize=7, frameon=False)
    return _save(plt, fig, path, title or "error vs cost (labels: dt in ms)", (0, 0.04, 1, 0.97))


def stability_plot(rows: list[dict], path: Path) -> Path:
    """Largest stable dt vs stiffness per integrator and body, with dt_max(ω, c) and 2/ω lines."""
    from deform_sim_ros.core.stability import dt_max

    plt = _plt()
    bodies = []
    for r in rows:
        if r["body"] not in bodies:
            bodies.append(r["body"])
    fig, axes = plt.subplots(1, len(bodies), figsize=(5.2 * len(bodies), 4.0), squeeze=False)
    for ax, b in zip(axes[0], bodies):
        rb = [r for r in rows if r["body"] == b and r.get("status") == "ok"]
        xkey = "stiffness"
        for m in COLORS:
            rm = sorted([r for r in rb if r["method"] == m], key=lambda r: r[xkey])
            if not rm:
                continue
            k = np.array([r[xkey] for r in rm])
            meas = np.array([r["measured_dt"] for r in rm])
            cens = np.array([bool(r.get("censored")) for r in rm])
            th = np.array([r["theory_dt"] for r in rm])
            ax.loglog(k[~cens], meas[~cens], MARKERS[m], color=COLORS[m], ms=6, mfc="none",
                      label=f"{m.replace('_', ' ')} measured" + (" (finite run)" if m == "forward_euler" else ""))
            if cens.any():       # drawn side by side (×1.25 per method) so that they do not hide each other
                nudge = 1.25 ** list(COLORS).index(m)
                ax.loglog(k[cens] * nudge, meas[cens], "^", color=COLORS[m], ms=5,
                          label=f"{m.replace('_', ' ')}: stable at every dt ≤ cap")
            if m != "implicit_euler":
                ax.loglog(k, np.where(np.isfinite(th) & (th > 0), th, np.nan), "-", color=COLORS[m], lw=1,
                          label=f"{m.replace('_', ' ')} theory dt_max(ω_max, c)")
        rr = sorted([r for r in rb if r["method"] == "symplectic_euler"], key=lambda r: r[xkey])
        if rr:
            ax.loglog([r[xkey] for r in rr], [r["two_over_omega"] for r in rr], "k--", lw=0.8, label="2/ω_max")
        ax.axhline(0.1, color="grey", lw=0.5, ls=":")
        ax.set_xlabel("spring stiffness k, N/m" + (" (Navier: E = k / mean edge)" if "sphere" in b else ""), fontsize=8)
        ax.set_ylabel("largest stable dt, s", fontsize=8)
        ax.set_title(b, fontsize=9)
        ax.grid(True, which="major", alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


MODEL_COLORS = {"navier_fd": "tab:blue", "linear_fem": "tab:orange", "corotational_fem": "tab:green",
                "mass_spring": "tab:red"}


def _model_color(m, i):
    return MODEL_COLORS.get(m, f"C{i % 10}")


def _log_decade(ax, values, empty_text="no reference"):
    """At least one decade on a log y axis (no crowded minor labels); a note on an empty panel."""
    from matplotlib.ticker import NullFormatter

    v = [x for x in values if x > 0 and math.isfinite(x)]
    if not v:
        ax.text(0.5, 0.5, empty_text, ha="center", va="center", fontsize=8, transform=ax.transAxes)
        return
    lo, hi = min(v), max(v)
    mid = math.sqrt(lo * hi)
    if hi / lo < 10:
        lo, hi = mid / math.sqrt(10), mid * math.sqrt(10)
    ax.set_ylim(lo / 1.3, hi * 1.3)
    ax.yaxis.set_minor_formatter(NullFormatter())


def fidelity_plot(rows: list[dict], path: Path) -> Path:
    """One panel per fidelity case: |rel_error| (rotation: the force ratio) vs icosphere level, a
    line per model."""
    plt = _plt()
    cases = list(dict.fromkeys(r["case"] for r in rows))
    models = list(dict.fromkeys(r["model"] for r in rows))
    ncol = min(4, max(1, len(cases)))
    nrow = int(math.ceil(len(cases) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.3 * ncol, 2.8 * nrow), squeeze=False)
    for ax, c in zip(axes.flat, cases):
        for i, m in enumerate(models):
            pts = sorted([r for r in rows if r["case"] == c and r["model"] == m and math.isfinite(r["rel_error"])],
                         key=lambda r: r["resolution"])
            if pts:
                ax.semilogy([r["resolution"] for r in pts], [max(abs(r["rel_error"]), 1e-6) for r in pts],
                            marker="o", ms=4, lw=1, color=_model_color(m, i), label=m)
        _log_decade(ax, [abs(r["rel_error"]) for r in rows if r["case"] == c and math.isfinite(r["rel_error"])])
        ax.set_xticks(sorted({r["resolution"] for r in rows}))
        ax.set_title(c + (" (force ratio)" if c == "rotation" else ""), fontsize=8)
        ax.set_xlabel("icosphere level", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes.flat[len(cases):]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("|relative error|", fontsize=7)
    return _legend_and_save(plt, fig, axes, path, "fidelity: error vs resolution (missing points: no reference)", 4)


def fidelity_pareto_plot(rows: list[dict], path: Path) -> Path:
    """One panel per case: |rel_error| vs CPU µs per step (probe pressing), every (model, level)
    a point labelled with its level, with the Pareto front over all models."""
    from matplotlib.ticker import NullFormatter

    from .sweep import pareto

    plt = _plt()
    ok = [r for r in rows if math.isfinite(r["rel_error"]) and r.get("cost_us_per_step") and r["rel_error"] != 0]
    cases = list(dict.fromkeys(r["case"] for r in ok))
    models = list(dict.fromkeys(r["model"] for r in rows))
    ncol = min(4, max(1, len(cases)))
    nrow = max(1, int(math.ceil(len(cases) / ncol)))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.3 * ncol, 2.8 * nrow), squeeze=False)
    for ax, c in zip(axes.flat, cases):
        pts = [r for r in ok if r["case"] == c]
        for i, m in enumerate(models):
            pm = sorted([r for r in pts if r["model"] == m], key=lambda r: r["cost_us_per_step"])
            if pm:
                ax.loglog([r["cost_us_per_step"] for r in pm], [abs(r["rel_error"]) for r in pm], marker="o",
                          ms=4, lw=0.8, color=_model_color(m, i), label=m)
        xy = [(r["cost_us_per_step"], abs(r["rel_error"])) for r in pts]
        fr = pareto(xy)
        ax.loglog([xy[i][0] for i in fr], [xy[i][1] for i in fr], color="k", lw=2.0, alpha=0.35, label="Pareto front")
        for r, p in zip(pts, xy):
            ax.annotate(f"{r['resolution']}", p, fontsize=6, xytext=(2, 2), textcoords="offset points")
        _log_decade(ax, [p[1] for p in xy])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(c, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes.flat[len(cases):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("CPU µs per step (probe pressing)", fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("|relative error|", fontsize=7)
    return _legend_and_save(plt, fig, axes, path, "fidelity: model error vs cost per step (labels: icosphere level)", 5)


def _legend_and_save(plt, fig, axes, path, title: str, ncol: int) -> Path:
    """One legend for all panels (each label once), the title, and the PNG at ``path``."""
    h, l = [], []
    for ax in axes.flat:
        hh, ll = ax.get_legend_handles_labels()
        for a, b in zip(hh, ll):
            if b not in l:
                h.append(a)
                l.append(b)
    fig.legend(h, l, loc="lower center", ncol=ncol, fontsize=7, frameon=False)
    return _save(plt, fig, path, title, (0, 0.05, 1, 0.96))


def _save(plt, fig, path, title: str, rect) -> Path:
    """The title, the layout within ``rect``, and the PNG at ``path`` (its folder made)."""
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=rect)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def reduced_pareto_plot(rows: list[dict], path: Path) -> Path:
    """Reduced models: probe-force and displacement RMS error vs median CPU µs per step, one line
    per body (scene: model × level), points labelled by the modal count R; the full model's cost
    as a vertical line."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), squeeze=False)
    groups = list(dict.fromkeys(r["scene"] for r in rows))          # one body (model × level) each
    for i, g in enumerate(groups):
        col = f"C{i}"
        red = sorted([r for r in rows if r["scene"] == g and r["modes"] > 0], key=lambda r: r["modes"])
        full = [r for r in rows if r["scene"] == g and r["modes"] == 0]
        for ax, key in zip(axes[0], ("force_rms_error_rel", "displacement_rms_error_rel")):
            ax.loglog([r["cost_us_per_step"] for r in red], [max(r[key], 1e-6) for r in red], "o-", color=col,
                      ms=4, lw=1.0, label=f"{g} reduced")
            for r in red:
                ax.annotate(f"R={r['modes']}", (r["cost_us_per_step"], max(r[key], 1e-6)), fontsize=6,
                            xytext=(2, 2), textcoords="offset points")
            for f in full:
                ax.axvline(f["cost_us_per_step"], color=col, ls="--", lw=0.8, label=f"{g} full model")
    for ax, t in zip(axes[0], ("probe force: RMS |F_red − F_full| / RMS |F_full|",
                               "displacement: RMS ‖u_red − u_full‖ / RMS ‖u_full‖")):
        ax.set_title(t, fontsize=8)
        ax.set_xlabel("median CPU µs per 1 ms step", fontsize=7)
        ax.set_ylabel("relative RMS error", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="major", alpha=0.3)
    axes[0, 0].axhline(0.03, color="k", lw=0.6, alpha=0.5)
    axes[0, 0].legend(fontsize=6, frameon=False)
    return _save(plt, fig, path, "reduced (modal + static correction) vs full model, sphere, press + stroke",
                 (0, 0, 1, 0.95))
