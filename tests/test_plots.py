"""matplotlib figures: built, labelled, saved as non-trivial PNGs; capsule surfaces exact."""

import sys

import matplotlib.colors as mcolors
import matplotlib.image as mimage
import numpy as np
import pytest
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from jaxdmp.geometry import Capsule
from jaxdmp.plots import (
    axes_3d,
    capsule_surface,
    plot_arm_3d,
    plot_curve,
    plot_paths_3d,
    plot_scaling,
    plot_time_series,
    plot_velocity_quiver,
    set_equal_3d,
)
from jaxdmp.viz import OBSTACLE_COLOR


def _png(path):
    img = mimage.imread(path)[..., :3]
    assert img.shape[0] > 200 and img.shape[1] > 200
    colours = np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50, "PNG is (nearly) a single colour"
    assert img.std() > 0.02
    return img


def _reddish_pixels(img):
    """Pixels with the obstacle colour's hue (translucent surfaces keep the hue)."""
    rgb = np.array([(OBSTACLE_COLOR >> 16) & 255, (OBSTACLE_COLOR >> 8) & 255,
                    OBSTACLE_COLOR & 255]) / 255.0
    hue = mcolors.rgb_to_hsv(rgb)[0]
    hsv = mcolors.rgb_to_hsv(img)
    dh = np.abs((hsv[..., 0] - hue + 0.5) % 1.0 - 0.5)
    return int(np.sum((dh < 0.04) & (hsv[..., 1] > 0.2)))


def _legend_texts(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


@pytest.fixture(scope="module")
def scene():
    t = np.linspace(0.0, 2.0, 80)
    start, goal = np.array([0.5, -0.4, 0.3]), np.array([0.5, 0.4, 0.5])
    s = (t / t[-1])[:, None]
    straight = start + s * (goal - start)
    bump = np.zeros_like(straight)
    bump[:, 0] = 0.15 * np.sin(np.pi * s[:, 0])
    obstacles = Capsule(np.array([[0.5, 0.0, 0.4], [0.45, 0.2, 0.2], [0.7, -0.2, 0.5]]),
                        np.array([[0.5, 0.0, 0.4], [0.45, 0.2, 0.45], [0.7, -0.2, 0.5]]),
                        np.array([0.07, 0.04, 0.05]))
    return dict(t=t, start=start, goal=goal, paths={"gamma = 0": straight,
                                                     "gamma = 35": straight + bump},
                obstacles=obstacles)


def test_capsule_surface_lies_on_the_capsule():
    # Distance from every surface vertex to the segment (clamped projection) equals the radius.
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b = rng.normal(size=3), rng.normal(size=3)
        r = rng.uniform(0.05, 0.5)
        x, y, z = capsule_surface(a, b, r, n=12)
        p = np.stack([x, y, z], -1).reshape(-1, 3)
        d = b - a
        s = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
        dist = np.linalg.norm(p - (a + s[:, None] * d), axis=-1)
        np.testing.assert_allclose(dist, r, rtol=1e-12)
        # Both caps reach past the endpoints by the radius along the axis.
        u = (b - a) / np.linalg.norm(b - a)
        proj = (p - a) @ u
        np.testing.assert_allclose([proj.min(), proj.max()],
                                   [-r, np.linalg.norm(b - a) + r], atol=1e-6)


def test_plot_paths_3d(scene, tmp_path):
    views = [(25, -60), (90, -90), (0, 0)]
    fig = plot_paths_3d(scene["paths"], scene["obstacles"], scene["goal"], scene["start"],
                        views=views, title="Fig. 4", save=tmp_path / "paths.png", dpi=90)
    assert len(fig.axes) == len(views)
    # The axis pointing at the viewer (z from the top, x from the front) loses its labels.
    hidden = [None, 2, 0]
    for ax, (elev, azim), h in zip(fig.axes, views, hidden):
        labels = [ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()]
        assert labels == [("" if i == h else f"{c} [m]") for i, c in enumerate("xyz")]
        assert (ax.elev, ax.azim) == (elev, azim)
        surfaces = [c for c in ax.collections if isinstance(c, Poly3DCollection)]
        assert len(surfaces) == 3  # one surface per obstacle
        assert len(ax.get_lines()) == 2
    assert set(_legend_texts(fig.axes[0])) == {"gamma = 0", "gamma = 35", "obstacles",
                                               "start", "goal"}
    img = _png(tmp_path / "paths.png")
    assert _reddish_pixels(img) > 500


def test_plot_paths_3d_masks_spheres_and_arms(scene, tmp_path):
    centres, radii = np.array([[0.5, 0.0, 0.4], [0.6, 0.1, 0.3]]), np.array([0.05, 0.08])
    arm = Capsule(np.array([[0, 0, 0], [0, 0, 0.3]]), np.array([[0, 0, 0.3], [0.3, 0, 0.5]]),
                  np.array([0.05, 0.04]))
    fig = plot_paths_3d(scene["paths"]["gamma = 35"], (centres, radii),
                        obstacle_mask=np.array([True, False]), arms={"second arm": arm},
                        save=tmp_path / "masked.png", dpi=90)
    ax = fig.axes[0]
    assert len([c for c in ax.collections if isinstance(c, Poly3DCollection)]) == 1
    assert "second arm" in _legend_texts(ax)
    _png(tmp_path / "masked.png")


def test_plot_time_series_scalar_with_safety(scene, tmp_path):
    t = scene["t"]
    fig = plot_time_series(t, {"arm-arm": 0.1 + 0.05 * np.cos(3 * t), "link-obstacle":
                               0.2 + 0.0 * t}, "clearance [m]", safety=0.05,
                           title="clearance", save=tmp_path / "clearance.png", dpi=90)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "time [s]" and ax.get_ylabel() == "clearance [m]"
    assert "safety margin" in _legend_texts(ax)
    levels = [ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert levels == [0.05]
    _png(tmp_path / "clearance.png")


def test_plot_time_series_vectors(scene, tmp_path):
    t = scene["t"]
    v = np.gradient(scene["paths"]["gamma = 35"], t, axis=0)
    fig = plot_time_series(t, {"velocity": v}, "velocity [m/s]", save=tmp_path / "vel.png", dpi=90)
    assert len(fig.axes) == 1 and set(_legend_texts(fig.axes[0])) == {"x", "y", "z"}
    _png(tmp_path / "vel.png")
    fig = plot_time_series(t, {"arm 1": v, "arm 2": -v}, "velocity [m/s]",
                           save=tmp_path / "vel2.png", dpi=90)
    assert [ax.get_ylabel() for ax in fig.axes] == [f"{c} velocity [m/s]" for c in "xyz"]
    assert all(len(ax.get_lines()) == 2 for ax in fig.axes)
    _png(tmp_path / "vel2.png")
    with pytest.raises(ValueError, match="do not mix"):
        plot_time_series(t, {"a": v, "b": t}, "m")


def test_plot_velocity_quiver(scene, tmp_path):
    p = scene["paths"]["gamma = 35"]
    v = np.gradient(p, scene["t"], axis=0)
    fig = plot_velocity_quiver(p, v, every=4, obstacles=scene["obstacles"], goal=scene["goal"],
                               start=scene["start"], save=tmp_path / "quiver.png", dpi=90)
    (ax,) = fig.axes
    labels = _legend_texts(ax)
    assert any(lab.startswith("velocity (1 m/s =") for lab in labels)
    assert "obstacles" in labels and ax.get_zlabel() == "z [m]"
    _png(tmp_path / "quiver.png")


def test_plot_arm_3d_two_arms(tmp_path):
    fig, ax = axes_3d()
    arm = Capsule(np.array([[0, 0, 0], [0, 0, 0.4], [0, 0, 0.8]], float),
                  np.array([[0, 0, 0.4], [0, 0, 0.8], [0.4, 0, 0.8]], float),
                  np.array([0.06, 0.05, 0.04]))
    other = Capsule(arm.a + [0.0, 0.8, 0.0], arm.b + [0.0, 0.8, 0.0], arm.radius)
    plot_arm_3d(ax, arm, "C0", label="arm 1")
    plot_arm_3d(ax, other, "C1", label="arm 2", surface=True)
    assert len(ax.get_lines()) == 6
    assert len([c for c in ax.collections if isinstance(c, Poly3DCollection)]) == 3
    set_equal_3d(ax)
    lims = np.array([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()])
    np.testing.assert_allclose(np.diff(lims, axis=1)[:, 0], np.diff(lims, axis=1)[0, 0])
    assert lims[1, 1] >= 0.8 + 0.06 and lims[2, 1] >= 0.8 + 0.06  # surfaces stay inside
    assert ax.get_xlabel() == "x [m]"
    ax.legend()
    fig.savefig(tmp_path / "arms.png")
    _png(tmp_path / "arms.png")


def test_plot_scaling(tmp_path):
    xs = np.array([1, 8, 64, 512, 4096])
    fig = plot_scaling(xs, {"jaxdmp": 2e-6 * xs + 1e-5, "peer": (xs[:3], 1e-4 * xs[:3])},
                       "batch size", "time per step [s]",
                       reference_points={"seed (Table I)": (1, 2e-4)},
                       save=tmp_path / "scaling.png", dpi=90)
    (ax,) = fig.axes
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert ax.get_ylabel() == "time per step [s]"
    assert "seed (Table I)" in _legend_texts(ax)
    _png(tmp_path / "scaling.png")


def test_plot_curve(tmp_path):
    hist = [{"loss": 1.0 / (i + 1), "gamma": 20 + i} for i in range(30)]
    fig = plot_curve(hist, units={"gamma": "1/s"}, logy=["loss"], save=tmp_path / "curve.png",
                     dpi=90)
    assert [ax.get_ylabel() for ax in fig.axes] == ["loss", "gamma [1/s]"]
    assert fig.axes[0].get_yscale() == "log" and fig.axes[1].get_yscale() == "linear"
    assert fig.axes[-1].get_xlabel() == "iteration"
    _png(tmp_path / "curve.png")
    fig = plot_curve({"loss": np.exp(-np.arange(10.0))}, logy=True)
    assert fig.axes[0].get_yscale() == "log"


def test_missing_matplotlib_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.backends.backend_agg", None)
    with pytest.raises(ImportError, match=r"jaxdmp\[views\]"):
        plot_curve({"loss": [1.0, 0.5]})
