"""Figures of fracture results (matplotlib figures without pyplot): the damage map at each snapshot with the
crack path, as the branching papers show it, and the crack tip's position over time (with the full-PD
reference for a coupled run); for an adaptive run (``schwarz.adaptive``, docs/adaptive.md) the PD region's
outline at the start and after each adaptation over the final damage map, and the PD share of the nodes over time.

Lengths in mm from the tip of the pre-existing crack (the metrics' origin), time in us, damage phi (-).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

from pdfe.coupling_manager.results import Result
from pdfe.reproduction.figures import LEGEND_FONTSIZE, SMALL_FONTSIZE, grid_text, new_figure
from pdfe.reproduction.figures import pd_reference as _pd_reference
from pdfe.reproduction.figures import save as _save


def notch_tip(case) -> np.ndarray:
    """The tip (m) of the pre-existing crack: the end with the larger x of the cracks (the metrics' origin)."""
    tips = [max(((c.x0, c.y0), (c.x1, c.y1))) for c in case.cracks or []]
    g = case.geometry
    return np.array(max(tips) if tips else (g.x0, g.y0 + 0.5 * g.Ly))


def plot_fracture(runs: list[Result], out: Path, name: str = "plot", reference: bool = True) -> list[Path]:
    """Per run: the damage map at every snapshot (FE region shaded, the coupling interface dashed) and the
    crack tip x over time (the full-PD reference beside a coupled run's)."""
    files: list[Path] = []
    for k, r in enumerate(runs):
        res, case = r.arrays, r.case
        if "damage_pd" not in res:
            continue
        times = np.asarray(res["snapshot_t"])
        o = notch_tip(case)
        x = (np.asarray(res["x_pd"]) - o) * 1e3
        ncol = times.size + 1
        fig = new_figure(figsize=(4.2 * ncol, 3.3))
        axes = fig.subplots(1, ncol, squeeze=False)
        g = case.geometry
        extent = np.array([g.x0, g.x0 + g.Lx, g.y0, g.y0 + g.Ly]) - np.repeat(o, 2)
        for j, t in enumerate(times):
            ax = axes[0, j]
            sc = _damage_image(ax, x, np.asarray(res["damage_pd"][j]), case.pd.dx * 1e3)
            if "x_fe" in res:  # the FE region of a coupled run
                xf = (np.asarray(res["x_fe"]) - o) * 1e3
                ax.axvspan(xf[:, 0].min(), xf[:, 0].max(), color="0.85", zorder=0, lw=0)
                ax.axvline((case.coupling.x_interface - o[0]) * 1e3, color="c", lw=0.8, ls="--")
            ax.set_xlim(extent[0] * 1e3, extent[1] * 1e3)
            ax.set_ylim(extent[2] * 1e3, extent[3] * 1e3)
            ax.set_aspect("equal")
            ax.set_title(f"damage at t = {t * 1e6:.1f} us", fontsize=9)
            ax.set_xlabel("x from the notch tip (mm)")
        axes[0, 0].set_ylabel("y (mm)")
        fig.colorbar(sc, ax=axes[0, times.size - 1], label="damage phi", shrink=0.8)
        ax = axes[0, -1]
        method = r.metrics.get("method", "")
        tt, tip = np.asarray(res["crack_tip_t"]) * 1e6, np.asarray(res["crack_tip_x"]) * 1e3
        ax.plot(tt, tip, "-", color="C0", lw=1.5, label=f"{method} ({case.pd.dx * 1e3:.3g} mm grid)")
        ref = _pd_reference(case) if reference and method != "pd" else None
        if ref is not None and "crack_tip_t" in ref:
            ax.plot(
                np.asarray(ref["crack_tip_t"]) * 1e6,
                np.asarray(ref["crack_tip_x"]) * 1e3,
                "--",
                color="k",
                lw=1.0,
                label="full PD, same grid",
            )
        tb = r.metrics.get("crack_branching_time")
        if tb is not None and np.isfinite(tb):
            ax.axvline(tb * 1e6, color="C3", lw=0.8, ls=":", label=f"branching at {tb * 1e6:.1f} us")
        ax.set_xlabel("t (us)")
        ax.set_ylabel("crack tip x (mm)")
        ax.set_title("crack tip (phi > 0.35)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=LEGEND_FONTSIZE, loc="upper left")
        fig.suptitle(f"{case.name} / {method}; {grid_text(case)}", fontsize=SMALL_FONTSIZE)
        files += _save(fig, out, f"{name}_fracture_{k}" if len(runs) > 1 else f"{name}_fracture")
        if "pd_share_t" in res and r.metrics.get("adaptive"):
            files += plot_pd_region(r, out, f"{name}_pd_region_{k}" if len(runs) > 1 else f"{name}_pd_region")
    return files


def pd_outlines(case, adaptations: list[dict]) -> list[tuple[float, float, float]]:
    """(t (s), x_I, x_Ib (m)) of an adaptive run's PD band at the start and after each adaptation (metrics.json's
    ``adaptations``): the fixed left interface and the right one then (the plate's right edge once PD reaches
    it)."""
    g = case.geometry
    edge = g.x0 + g.Lx
    out = [(0.0, case.coupling.x_interface, case.coupling.x_interface_right)]
    for m in adaptations:
        out.append((m["t"], case.coupling.x_interface, edge if m["x_right_to"] is None else m["x_right_to"]))
    return out


def plot_pd_region(r: Result, out: Path | None, name: str) -> list[Path]:
    """An adaptive run's PD region: left, the band's outline (x_I to x_Ib over the plate's height) at the start
    and after each adaptation, drawn over the final snapshot's damage map (FE grey), the legend naming each
    outline's time; right, the share of the nodes that are PD over time (result.npz ``pd_share_t``,
    ``pd_share``)."""
    res, case = r.arrays, r.case
    g = case.geometry
    o = notch_tip(case)
    outlines = pd_outlines(case, r.metrics.get("adaptations") or [])
    fig = new_figure(figsize=(10.0, 3.9))
    ax, ax_s = fig.subplots(1, 2, width_ratios=[1.7, 1.0])
    ax.set_facecolor("0.85")  # the FE region at the end (no PD node there)
    x = (np.asarray(res["x_pd"]) - o) * 1e3
    sc = _damage_image(ax, x, np.asarray(res["damage_pd"][-1]), case.pd.dx * 1e3)
    fig.colorbar(sc, ax=ax, label="damage phi", shrink=0.8)
    yb, yt = (g.y0 - o[1]) * 1e3, (g.y0 + g.Ly - o[1]) * 1e3
    colours = matplotlib.colormaps["winter"](np.linspace(0.0, 1.0, len(outlines)))
    for i, ((t, xl, xr), c) in enumerate(zip(outlines, colours)):
        a, b = (xl - o[0]) * 1e3, (xr - o[0]) * 1e3
        what = "start" if i == 0 else f"adaptation {i}"
        edge = " (the right edge)" if i and r.metrics["adaptations"][i - 1]["x_right_to"] is None else ""
        ax.plot(
            [a, b, b, a, a],
            [yb, yb, yt, yt, yb],
            color=c,
            lw=1.4,
            ls="-" if i else "--",
            clip_on=False,
            label=f"{what}, t = {t * 1e6:.2f} us: x_Ib = {b:.1f} mm{edge}",
        )
    ax.set_xlim((g.x0 - o[0]) * 1e3, (g.x0 + g.Lx - o[0]) * 1e3)
    ax.set_ylim(yb, yt)
    ax.set_aspect("equal")
    ax.set_xlabel("x from the notch tip (mm)")
    ax.set_ylabel("y (mm)")
    t_end = float(np.asarray(res["snapshot_t"])[-1]) if np.asarray(res["snapshot_t"]).size else float("nan")
    ax.set_title(
        f"PD region (x_I = {(case.coupling.x_interface - o[0]) * 1e3:.1f} mm fixed to x_Ib) over the damage "
        f"at t = {t_end * 1e6:.1f} us",
        fontsize=SMALL_FONTSIZE,
    )
    ts, share = np.asarray(res["pd_share_t"]) * 1e6, np.asarray(res["pd_share"])
    ax_s.step(ts, share, where="post", color="C0", lw=1.5, label="PD share of the nodes")
    ax_s.plot(ts[1:-1], share[1:-1], "o", color="C3", ms=4, label="after an adaptation")
    ax_s.set_ylim(0.0, 1.02)
    ax_s.set_xlabel("t (us)")
    ax_s.set_ylabel("PD nodes / all nodes")
    ax_s.set_title(f"PD share: {share[0]:.2f} at the start, {share[-1]:.2f} at the end", fontsize=SMALL_FONTSIZE)
    ax_s.grid(alpha=0.3)
    handles, labels = [], []
    for a_ in (ax, ax_s):
        h, lab = a_.get_legend_handles_labels()
        handles, labels = handles + h, labels + lab
    fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=LEGEND_FONTSIZE, frameon=False)
    fig.suptitle(
        f"{case.name} / {r.metrics.get('method', '')}, adaptive: {len(outlines) - 1} "
        f"adaptation{'' if len(outlines) == 2 else 's'}; {grid_text(case)}",
        fontsize=SMALL_FONTSIZE,
    )
    return _save(fig, out, name)


def _damage_image(ax, x: np.ndarray, phi: np.ndarray, dx: float):
    """phi on the grid nodes ``x`` (mm) as an image of dx-sized cells (NaN where the grid has no node), so that
    every node shows at its own place whatever the figure's size."""
    ix = np.rint((x[:, 0] - x[:, 0].min()) / dx).astype(np.int64)
    iy = np.rint((x[:, 1] - x[:, 1].min()) / dx).astype(np.int64)
    img = np.full((iy.max() + 1, ix.max() + 1), np.nan)
    img[iy, ix] = phi
    x0, y0 = x[:, 0].min() - 0.5 * dx, x[:, 1].min() - 0.5 * dx
    extent = (x0, x0 + img.shape[1] * dx, y0, y0 + img.shape[0] * dx)
    return ax.imshow(img, origin="lower", extent=extent, cmap="inferno", vmin=0, vmax=1, interpolation="nearest")
