"""plan.png: a top view (buildings, keep-out-height buildings, no-fly zones, pads, paths) and a 3-D view."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon as PolygonPatch  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from gcs_planner.files import write_bytes_atomic  # noqa: E402
from gcs_planner.planning.trajectories import Plan  # noqa: E402


def render_plan_png(plan: Plan) -> bytes:
    """The picture as PNG bytes (pure: no file I/O)."""
    h = np.asarray(plan.heights_m, float)
    n = h.shape[0]
    size = n * plan.cell_m
    (ax0, ay0), (ax1, ay1) = plan.area_m
    fig = plt.figure(figsize=(15, 7), dpi=100)
    top = fig.add_subplot(1, 2, 1)
    shown = np.ma.masked_where(h <= 0, h).T  # rows = y (j), columns = x (i)
    img = top.imshow(shown, origin="lower", extent=(0, size, 0, size), cmap="Greys", vmin=0,
                     vmax=max(float(h.max()), 1.0), interpolation="nearest")
    fig.colorbar(img, ax=top, fraction=0.046, pad=0.04, label="building height (m)")
    tall = h > plan.limits.altitude_max_m - plan.limits.clearance_m
    if tall.any():
        top.contour(np.arange(n) * plan.cell_m + plan.cell_m / 2, np.arange(n) * plan.cell_m + plan.cell_m / 2,
                    tall.T.astype(float), levels=[0.5], colors="darkred", linewidths=0.8)
    top.add_patch(Rectangle((ax0, ay0), ax1 - ax0, ay1 - ay0, fill=False, ec="black", ls="--", lw=1))
    for zone in plan.no_fly_zones:
        top.add_patch(PolygonPatch(np.asarray(zone), closed=True, fc=(1, 0, 0, 0.2), ec="red", lw=1.2))
    colours = plt.get_cmap("tab20" if len(plan.drones) > 10 else "tab10")
    verified = plan.metrics.verified if plan.metrics is not None else None
    for k, d in enumerate(plan.drones):
        w = d.as_array()
        col = colours(k % colours.N)
        top.plot(w[:, 0], w[:, 1], "-", color=col, lw=1.2)
        sweep = np.array([i for i, p in enumerate(d.presets_m) if p is not None], dtype=int)
        if len(sweep):
            top.plot(w[sweep, 0], w[sweep, 1], ".", color=col, ms=3)
        top.plot(*d.pad_m, "s", color=col, ms=6, mec="black")
        top.annotate(str(d.id), d.pad_m, textcoords="offset points", xytext=(4, 4), fontsize=7)
    top.set_xlim(ax0, ax1)
    top.set_ylim(ay0, ay1)
    top.set_aspect("equal")
    top.set_xlabel("x east (m)")
    top.set_ylabel("y north (m)")
    state = {True: "verified", False: "NOT verified", None: "unverified"}[verified]
    top.set_title(f"{plan.scenario} / {plan.method}: {len(plan.drones)} drones, {state}")
    view = fig.add_subplot(1, 2, 2, projection="3d")
    step = max(1, n // 60)
    xs = (np.arange(0, n, step) + 0.5) * plan.cell_m
    hx = h[::step, ::step]
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    view.plot_surface(gx, gy, hx, cmap="Greys", alpha=0.35, linewidth=0, antialiased=False, rstride=1, cstride=1)
    for k, d in enumerate(plan.drones):
        w = d.as_array()
        view.plot(w[:, 0], w[:, 1], w[:, 2], "-", color=colours(k % colours.N), lw=1.2)
    view.set_xlabel("x (m)")
    view.set_ylabel("y (m)")
    view.set_zlabel("z (m)")
    view.set_zlim(0, max(plan.limits.altitude_max_m, float(h.max())) * 1.05)
    view.set_title(f"band {plan.limits.altitude_min_m:g}-{plan.limits.altitude_max_m:g} m, "
                   f"clearance {plan.limits.clearance_m:g} m")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def plot_plan(plan: Plan, path: Path) -> None:
    """Write plan.png atomically."""
    write_bytes_atomic(Path(path), render_plan_png(plan))
