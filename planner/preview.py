"""preview.png: the yard, obstacles, swaths and each sortie's path in its own colour."""

from __future__ import annotations

import io
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402
from matplotlib.patches import PathPatch  # noqa: E402
from matplotlib.path import Path as MplPath  # noqa: E402

from planner.coverage import sweep_legs  # noqa: E402
from planner.model import Area, Plan, area_parts  # noqa: E402


def _patch(area: Area, **kw: object) -> PathPatch:
    verts, codes = [], []
    for poly in area_parts(area):
        for ring in (poly.exterior, *poly.interiors):
            c = shapely.get_coordinates(ring)
            verts.extend(c)
            codes.extend([MplPath.MOVETO] + [MplPath.LINETO] * (len(c) - 2) + [MplPath.CLOSEPOLY])
    return PathPatch(MplPath(np.asarray(verts), codes), **kw)


def format_duration(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min" if h else f"{m} min {s:02d} s"


def render_preview(plan: Plan, dpi: int = 110) -> bytes:
    """The preview as PNG bytes."""
    y = plan.yard
    fig, ax = plt.subplots(figsize=(10, 8), dpi=dpi)
    try:
        ax.add_patch(_patch(y.boundary, facecolor="#eeeeea", edgecolor="#444444", lw=1.2, label="yard"))
        for k, ob in enumerate(y.obstacles):
            ax.add_patch(_patch(ob, facecolor="#8a8a8a", edgecolor="#333333", lw=0.8,
                                label="obstacle" if k == 0 else None))
        legs = sweep_legs(plan.route)
        for k, leg in enumerate(legs):
            ax.plot(leg[:, 0], leg[:, 1], color="#bbbbbb", lw=3.0, solid_capstyle="butt", zorder=1,
                    label="swaths" if k == 0 else None)
        cmap = plt.get_cmap("tab10" if len(plan.sorties) <= 10 else "tab20")
        for s in plan.sorties:
            xy = s.xy
            ax.plot(xy[:, 0], xy[:, 1], color=cmap((s.index - 1) % cmap.N), lw=0.9, zorder=2,
                    label=f"sortie {s.index}" if len(plan.sorties) <= 12 else None)
        ax.plot(*y.dock_xy, marker="*", ms=16, color="#d62728", mec="black", zorder=3, ls="none", label="dock")
        minx, miny, maxx, maxy = y.boundary.bounds
        pad = 0.04 * max(maxx - minx, maxy - miny)
        ax.set_xlim(minx - pad, maxx + pad)
        ax.set_ylim(miny - pad, maxy + pad)
        ax.set_aspect("equal")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_title(f"{y.name}: sweep plan")
        info = (f"altitude {plan.altitude_m:.1f} m · spacing {plan.spacing_m:.1f} m · angle {plan.angle_deg:.0f}°\n"
                f"{len(plan.sorties)} sortie(s) · {plan.length_m / 1000:.2f} km · "
                f"{format_duration(plan.duration_s)} · coverage {100 * plan.coverage_ratio:.1f}%")
        ax.text(0.01, 0.99, info, transform=ax.transAxes, va="top", ha="left", fontsize=9,
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "#999999"})
        ax.legend(loc="lower right", fontsize=8, framealpha=0.85)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", bbox_inches="tight")
        return buf.getvalue()
    finally:
        plt.close(fig)


def write_preview(path: str | os.PathLike[str], plan: Plan) -> None:
    """Write preview.png atomically."""
    from yardcore.atomic_io import write_bytes_atomic
    write_bytes_atomic(path, render_preview(plan))
