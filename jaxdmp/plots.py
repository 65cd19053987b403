"""matplotlib figures for the experiments: paths through obstacles, time series, velocity
vectors, arms, benchmark scaling and tuning curves.

Every function builds its own `matplotlib.figure.Figure` on an Agg canvas (no pyplot, so no
global figure registry and no change to the user's backend), returns it, and saves a PNG when
`save` is a path. Inputs are host arrays (NumPy or JAX); capsules are `jaxdmp.Capsule`s.
matplotlib is imported lazily: it is part of the optional `jaxdmp[views]` extra.
Units: metres, seconds, metres per second.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np

from jaxdmp.viz import OBSTACLE_COLOR, as_capsule_np, capsule_pose

__all__ = [
    "axes_3d",
    "capsule_surface",
    "plot_arm_3d",
    "plot_curve",
    "plot_paths_3d",
    "plot_scaling",
    "plot_time_series",
    "plot_velocity_quiver",
    "set_equal_3d",
]

_EXTRA_HINT = "install the optional views extra: pip install 'jaxdmp[views]'"
_OBSTACLE = f"#{OBSTACLE_COLOR:06x}"
_XYZ_LABELS = ("x [m]", "y [m]", "z [m]")


def _figure(figsize):
    """A Figure on an Agg canvas (no pyplot state)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        raise ImportError(f"jaxdmp.plots needs matplotlib; {_EXTRA_HINT}") from err
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _finish(fig, save, dpi):
    if save is not None:
        save = os.fspath(save)
        parent = os.path.dirname(save)
        if parent:
            os.makedirs(parent, exist_ok=True)
        fig.savefig(save, dpi=dpi)
    return fig


def _points(x, name: str) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.shape[-1:] != (3,):
        raise ValueError(f"{name}: expected last axis 3, got shape {x.shape}")
    return x


def _path_dict(paths) -> dict[str, np.ndarray]:
    if isinstance(paths, Mapping):
        out = {str(k): _points(v, f"paths[{k!r}]") for k, v in paths.items()}
    else:
        out = {"path": _points(paths, "paths")}
    for k, v in out.items():
        if v.ndim != 2:
            raise ValueError(f"paths[{k!r}]: expected (T, 3), got {v.shape}")
    return out


def _obstacle_arrays(obstacles, mask):
    """Obstacles as flat (a, b, r): a Capsule, or spheres as a (centres (O, 3), radii (O,))."""
    if obstacles is None:
        return None
    if isinstance(obstacles, tuple) and len(obstacles) == 2:
        c = _points(obstacles[0], "obstacles centres").reshape(-1, 3)
        r = np.broadcast_to(np.asarray(obstacles[1], np.float64), c.shape[:1])
        a, b = c, c
    else:
        a, b, r = as_capsule_np(obstacles, "obstacles")
        a, b, r = a.reshape(-1, 3), b.reshape(-1, 3), r.reshape(-1)
    if mask is not None:
        keep = np.broadcast_to(np.asarray(mask, bool).reshape(-1), r.shape)
        a, b, r = a[keep], b[keep], r[keep]
    return a, b, r


def capsule_surface(a, b, radius, n: int = 12):
    """Surface grid (X, Y, Z), each (2n, 2n), of the capsule [a, b] with `radius` (metres).

    A sphere whose two hemispheres are pushed apart along the axis by |b - a|: the band between
    them is the cylinder. Suitable for `Axes3D.plot_surface`.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    h = float(np.linalg.norm(b - a))
    u = np.linspace(0.0, 2.0 * np.pi, 2 * n)
    v = np.concatenate([np.linspace(0.0, 0.5 * np.pi, n), np.linspace(0.5 * np.pi, np.pi, n)])
    shift = np.where(np.arange(2 * n) < n, 0.5 * h, -0.5 * h)
    local = np.stack([
        radius * np.outer(np.sin(v), np.cos(u)),
        radius * np.outer(np.cos(v), np.ones_like(u)) + shift[:, None],
        radius * np.outer(np.sin(v), np.sin(u)),
    ], axis=-1)
    pose = capsule_pose(a, b)
    world = local @ pose[:3, :3].T + pose[:3, 3]
    return world[..., 0], world[..., 1], world[..., 2]


def _draw_capsules(ax, a, b, r, color, alpha):
    arts = []
    for i in range(r.shape[0]):
        x, y, z = capsule_surface(a[i], b[i], r[i])
        arts.append(ax.plot_surface(x, y, z, color=color, alpha=alpha, linewidth=0,
                                    edgecolor="none", shade=True, antialiased=False))
    return arts


def _capsule_extent(a, b, r) -> np.ndarray:
    """(2k, 3) points bounding the capsules (endpoints +- radius per axis)."""
    lo = np.minimum(a, b) - r[:, None]
    hi = np.maximum(a, b) + r[:, None]
    return np.concatenate([lo, hi])


def _equal_limits(ax, points: np.ndarray, pad: float = 0.05) -> None:
    """Equal metric scale on the three axes around `points` (N, 3), so spheres look round."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * (1.0 + pad) + 1e-3
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))


def _label_3d(ax):
    ax.set_xlabel(_XYZ_LABELS[0])
    ax.set_ylabel(_XYZ_LABELS[1])
    ax.set_zlabel(_XYZ_LABELS[2])


def _declutter(ax, elev: float, azim: float) -> None:
    """Hides the tick labels of an axis that points at the viewer (they pile up in a dot)."""
    az = azim % 180.0
    if abs(abs(elev) - 90.0) < 5.0:
        ax.set_zticklabels([])
        ax.set_zlabel("")
    elif abs(elev) < 5.0 and min(az, 180.0 - az) < 5.0:
        ax.set_xticklabels([])
        ax.set_xlabel("")
    elif abs(elev) < 5.0 and abs(az - 90.0) < 5.0:
        ax.set_yticklabels([])
        ax.set_ylabel("")


def axes_3d(figsize=(6.0, 5.5), view: tuple[float, float] = (25, -60)):
    """A new Figure with one 3D axes labelled in metres: `(fig, ax)`, e.g. for `plot_arm_3d`."""
    fig = _figure(figsize)
    ax = fig.add_subplot(projection="3d")
    _label_3d(ax)
    ax.view_init(elev=view[0], azim=view[1])
    return fig, ax


def set_equal_3d(ax) -> None:
    """Expands a 3D axes' current limits to a cube: equal metric scale, round spheres."""
    lims = np.array([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()])
    _equal_limits(ax, lims.T, pad=0.0)


def plot_arm_3d(ax, capsules, color="C0", *, label: str | None = None,
                linewidth: float = 6.0, surface: bool = False, alpha: float = 0.35,
                joints: bool = True) -> list:
    """Draws an arm's capsules into a 3D axes: thick segments a -> b, joint dots, and with
    `surface` the capsule surfaces (metres).

    Args:
        ax: a 3D `Axes` (`fig.add_subplot(projection="3d")`).
        capsules: Capsule of any batch shape, typically (L,).
        color: a matplotlib colour.
        label: legend label (given to the first segment only).
    Returns:
        The artists drawn.
    """
    a, b, r = as_capsule_np(capsules)
    a, b, r = a.reshape(-1, 3), b.reshape(-1, 3), r.reshape(-1)
    arts = []
    for i in range(r.shape[0]):
        seg = np.stack([a[i], b[i]])
        arts += ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color=color, linewidth=linewidth,
                        solid_capstyle="round", label=label if i == 0 else None)
    if joints and r.shape[0]:
        ends = np.concatenate([a, b[-1:]])
        arts.append(ax.scatter(ends[:, 0], ends[:, 1], ends[:, 2], color="k", s=8,
                               depthshade=False))
    if surface:
        arts += _draw_capsules(ax, a, b, r, color, alpha)
    return arts


def plot_paths_3d(paths, obstacles=None, goal=None, start=None, *, obstacle_mask=None,
                  arms: Mapping | None = None, views: Sequence[tuple[float, float]] = ((25, -60),),
                  title: str | None = None, obstacle_alpha: float = 0.3, figsize=None,
                  save=None, dpi: int = 150):
    """End-effector paths through obstacles, seen from several views (seed Figs. 4, 6, 9).

    Args:
        paths: dict name -> (T, 3) path, metres (or one (T, 3) array).
        obstacles: Capsule (O,) (spheres are zero-length capsules) or spheres as a tuple
            (centres (O, 3), radii (O,)); drawn as translucent surfaces.
        goal: (3,) point, metres.
        start: (3,) point, metres.
        obstacle_mask: optional bool (O,); False obstacles are not drawn.
        arms: dict label -> Capsule (L,), drawn with `plot_arm_3d` (e.g. a second arm).
        views: (elevation, azimuth) pairs in degrees, one 3D axes each.
    Returns:
        The Figure (a PNG is written to `save` when given).
    """
    from matplotlib.patches import Patch

    paths = _path_dict(paths)
    obs = _obstacle_arrays(obstacles, obstacle_mask)
    views = list(views)
    if not views:
        raise ValueError("views: need at least one (elev, azim) pair")
    fig = _figure(figsize or (5.0 * len(views), 5.0))
    extent = [p for p in paths.values()]
    if obs is not None and obs[2].size:
        extent.append(_capsule_extent(*obs))
    for p in (goal, start):
        if p is not None:
            extent.append(_points(p, "goal/start").reshape(1, 3))
    arm_items = list((arms or {}).items())
    for _, caps in arm_items:
        ca, cb, cr = as_capsule_np(caps, "arms")
        extent.append(_capsule_extent(ca.reshape(-1, 3), cb.reshape(-1, 3), cr.reshape(-1)))
    extent = np.concatenate(extent)

    for k, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        handles = []
        for i, (name, p) in enumerate(paths.items()):
            handles += ax.plot(p[:, 0], p[:, 1], p[:, 2], color=f"C{i}", linewidth=2,
                               label=name)
        if obs is not None and obs[2].size:
            _draw_capsules(ax, *obs, _OBSTACLE, obstacle_alpha)
            handles.append(Patch(color=_OBSTACLE, alpha=0.5, label="obstacles"))
        for j, (name, caps) in enumerate(arm_items):
            handles.append(plot_arm_3d(ax, caps, f"C{len(paths) + j}", label=name)[0])
        if start is not None:
            s = _points(start, "start")
            handles.append(ax.scatter(*s, color="k", marker="o", s=40, label="start",
                                      depthshade=False))
        if goal is not None:
            g = _points(goal, "goal")
            handles.append(ax.scatter(*g, color="#27ae60", marker="*", s=160, label="goal",
                                      depthshade=False))
        _label_3d(ax)
        _equal_limits(ax, extent)
        ax.view_init(elev=elev, azim=azim)
        _declutter(ax, elev, azim)
        ax.set_title(f"view elev {elev:g}°, azim {azim:g}°", fontsize=9)
        if k == 0:
            ax.legend(handles=handles, loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title)
    return _finish(fig, save, dpi)


def plot_time_series(t, series, ylabel: str, *, xlabel: str = "time [s]",
                     title: str | None = None, safety=None, safety_label: str = "safety margin",
                     components: Sequence[str] = ("x", "y", "z"), stacked: bool | None = None,
                     logy: bool = False, figsize=None, save=None, dpi: int = 150):
    """Time series: field magnitude (Fig. 5), Cartesian velocities (Figs. 7, 10), clearance
    with a safety line (Figs. 8-10).

    Args:
        t: (T,) times, seconds (None: step index, and `xlabel` becomes "step").
        series: dict name -> (T,) or (T, 3); (T, 3) series are split into `components`.
        ylabel: y label with its unit, e.g. "clearance [m]" or "velocity [m/s]".
        safety: a level (or dict label -> level) drawn as a dashed horizontal line.
        stacked: vector series on one axes per component (default: when there are several
            vector series; a single one is drawn as three lines on one axes).
    Returns:
        The Figure.
    """
    series = {str(k): np.asarray(v, np.float64) for k, v in series.items()}
    if not series:
        raise ValueError("series: need at least one entry")
    n_t = next(iter(series.values())).shape[0]
    if t is None:
        t, xlabel = np.arange(n_t), "step"
    t = np.asarray(t, np.float64)
    for k, v in series.items():
        if v.shape[0] != t.shape[0] or v.ndim not in (1, 2):
            raise ValueError(f"series[{k!r}]: expected ({t.shape[0]},) or ({t.shape[0]}, C), "
                             f"got {v.shape}")
    vector = [k for k, v in series.items() if v.ndim == 2]
    if vector and len(vector) != len(series):
        raise ValueError("series: do not mix (T,) and (T, 3) entries in one plot")
    if stacked is None:
        stacked = len(vector) > 1
    n_rows = len(components) if (vector and stacked) else 1
    fig = _figure(figsize or (7.0, 2.2 * n_rows + 1.0 if n_rows > 1 else 4.0))
    axes = [fig.add_subplot(n_rows, 1, i + 1) for i in range(n_rows)]
    for i, (name, v) in enumerate(series.items()):
        if v.ndim == 1:
            axes[0].plot(t, v, color=f"C{i}", label=name)
        elif stacked:
            for c, ax in enumerate(axes):
                ax.plot(t, v[:, c], color=f"C{i}", label=name)
        else:
            for c in range(v.shape[1]):
                lab = components[c] if len(series) == 1 else f"{name} {components[c]}"
                axes[0].plot(t, v[:, c], color=f"C{c + 3 * i}", label=lab)
    levels = safety if isinstance(safety, Mapping) else (
        {} if safety is None else {safety_label: safety})
    for ax_i, ax in enumerate(axes):
        for j, (lab, level) in enumerate(levels.items()):
            ax.axhline(float(level), color="r" if j == 0 else f"C{6 + j}", linestyle="--",
                       linewidth=1.2, label=lab)
        ax.set_ylabel(f"{components[ax_i]} {ylabel}" if n_rows > 1 else ylabel)
        if logy:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[-1].set_xlabel(xlabel)
    for ax in axes[:-1]:
        ax.sharex(axes[-1])
    axes[0].set_title(title or f"{ylabel.split(' [')[0]} over time")
    return _finish(fig, save, dpi)


def plot_velocity_quiver(path, velocity, *, every: int | None = None, scale: float | None = None,
                         obstacles=None, goal=None, start=None, obstacle_mask=None,
                         view: tuple[float, float] = (25, -60), title: str | None = None,
                         figsize=None, save=None, dpi: int = 150):
    """Velocity vectors along an end-effector path (seed Fig. 7 style).

    Args:
        path: (T, 3) positions, metres.
        velocity: (T, 3), metres per second.
        every: draw one arrow every `every` steps (default: about 25 arrows).
        scale: seconds; an arrow is velocity * scale metres long (default: the longest arrow
            is a tenth of the path's extent).
        obstacles: as in `plot_paths_3d`.
        goal: as in `plot_paths_3d`.
        start: as in `plot_paths_3d`.
        obstacle_mask: as in `plot_paths_3d`.
    Returns:
        The Figure.
    """
    from matplotlib.patches import Patch

    p, v = _points(path, "path"), _points(velocity, "velocity")
    if p.ndim != 2 or v.shape != p.shape:
        raise ValueError(f"path and velocity: expected equal (T, 3) shapes, got {p.shape}, "
                         f"{v.shape}")
    every = max(int(every if every is not None else p.shape[0] // 25), 1)
    obs = _obstacle_arrays(obstacles, obstacle_mask)
    extent = [p] if obs is None or not obs[2].size else [p, _capsule_extent(*obs)]
    for q in (goal, start):
        if q is not None:
            extent.append(_points(q, "goal/start").reshape(1, 3))
    extent = np.concatenate(extent)
    if scale is None:
        vmax = float(np.max(np.linalg.norm(v, axis=-1), initial=0.0))
        span = float(np.max(np.ptp(extent, axis=0)))
        scale = 0.1 * span / vmax if vmax > 0 else 1.0

    fig = _figure(figsize or (6.0, 5.5))
    ax = fig.add_subplot(projection="3d")
    handles = ax.plot(p[:, 0], p[:, 1], p[:, 2], color="C0", linewidth=1.5,
                      label="end-effector path")
    idx = np.arange(0, p.shape[0], every)
    d = v[idx] * scale
    handles.append(ax.quiver(p[idx, 0], p[idx, 1], p[idx, 2], d[:, 0], d[:, 1], d[:, 2],
                             color="C1", linewidth=1.0, arrow_length_ratio=0.25,
                             label=f"velocity (1 m/s = {scale:.3g} m)"))
    if obs is not None and obs[2].size:
        _draw_capsules(ax, *obs, _OBSTACLE, 0.25)
        handles.append(Patch(color=_OBSTACLE, alpha=0.5, label="obstacles"))
    if start is not None:
        handles.append(ax.scatter(*_points(start, "start"), color="k", s=40, label="start",
                                  depthshade=False))
    if goal is not None:
        handles.append(ax.scatter(*_points(goal, "goal"), color="#27ae60", marker="*", s=160,
                                  label="goal", depthshade=False))
    _label_3d(ax)
    _equal_limits(ax, extent)
    ax.view_init(elev=view[0], azim=view[1])
    ax.legend(handles=handles, loc="upper left", fontsize=8)
    ax.set_title(title or "Cartesian velocity along the path")
    return _finish(fig, save, dpi)


def plot_scaling(xs, ys: Mapping, xlabel: str, ylabel: str, *, loglog: bool = True,
                 reference_points: Mapping | None = None, title: str | None = None,
                 figsize=None, save=None, dpi: int = 150):
    """Benchmark scaling: one line per method over a swept size.

    Args:
        xs: (N,) swept values (e.g. batch size).
        ys: dict name -> (N,) values (NaN: missing) or name -> (x_i, y_i) for a series on its
            own x values.
        xlabel: label with units, e.g. "batch size".
        ylabel: label with units, e.g. "time per step [µs]".
        reference_points: dict name -> (x, y) single point or (x (K,), y (K,)), drawn as
            markers (e.g. the seed's reported numbers).
    Returns:
        The Figure.
    """
    xs = np.asarray(xs, np.float64)
    fig = _figure(figsize or (6.0, 4.5))
    ax = fig.add_subplot()
    for i, (name, y) in enumerate(ys.items()):
        x = xs
        if isinstance(y, tuple) and len(y) == 2:
            x, y = np.asarray(y[0], np.float64), y[1]
        y = np.asarray(y, np.float64)
        if y.shape != x.shape:
            raise ValueError(f"ys[{name!r}]: shape {y.shape} does not match x {x.shape}")
        ax.plot(x, y, marker="o", markersize=4, color=f"C{i}", label=str(name))
    markers = "XPDs^v"
    for j, (name, pt) in enumerate((reference_points or {}).items()):
        px, py = (np.atleast_1d(np.asarray(c, np.float64)) for c in pt)
        ax.scatter(px, py, marker=markers[j % len(markers)], s=70, color="k",
                   edgecolor="w", zorder=3, label=str(name))
    if loglog:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return _finish(fig, save, dpi)


def plot_curve(history, *, xlabel: str = "iteration", units: Mapping[str, str] | None = None,
               logy: bool | Sequence[str] = (), title: str | None = None, figsize=None,
               save=None, dpi: int = 150):
    """Tuning curves: one stacked axes per recorded quantity (loss, gains, ...).

    Args:
        history: dict name -> (N,) values, or a list of per-step dicts.
        units: dict name -> unit shown in the y label, e.g. {"gamma": "1/s"}.
        logy: True for every axes, or the names to draw on a log scale.
    Returns:
        The Figure.
    """
    if isinstance(history, Sequence) and not isinstance(history, Mapping):
        keys = list(history[0]) if history else []
        history = {k: [h[k] for h in history] for k in keys}
    history = {str(k): np.asarray(v, np.float64) for k, v in history.items()}
    if not history:
        raise ValueError("history: need at least one recorded quantity")
    units = units or {}
    n = len(history)
    fig = _figure(figsize or (6.5, 1.9 * n + 1.0))
    axes = [fig.add_subplot(n, 1, i + 1) for i in range(n)]
    for i, (ax, (name, v)) in enumerate(zip(axes, history.items())):
        v = v.reshape(v.shape[0], -1)
        for c in range(v.shape[1]):
            ax.plot(np.arange(v.shape[0]), v[:, c], color=f"C{i}",
                    label=name if v.shape[1] == 1 else f"{name}[{c}]")
        ax.set_ylabel(f"{name} [{units[name]}]" if name in units else name)
        if logy is True or (not isinstance(logy, bool) and name in logy):
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    for ax in axes[:-1]:
        ax.sharex(axes[-1])
    axes[-1].set_xlabel(xlabel)
    axes[0].set_title(title or "tuning history")
    return _finish(fig, save, dpi)
