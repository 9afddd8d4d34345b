"""Every figure explains itself (people issue): each line, filled area or image that
draws data has a legend entry (itself, or a labelled artist of the same colour and style)
or a colour bar in its figure, and every axis has a label with a unit in brackets."""

import re

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

UNIT = re.compile(r"\[[^\]]+\]")


def _style(a):
    if isinstance(a, Line2D):
        return (matplotlib.colors.to_hex(a.get_color()), a.get_linestyle(), a.get_marker())
    fc = a.get_facecolor()
    return (matplotlib.colors.to_hex(fc[0]) if len(fc) else None, "fill", None)


def check_figure(fig):
    colorbar = any(getattr(ax, "_colorbar", None) is not None for ax in fig.axes)
    for ax in fig.axes:
        if getattr(ax, "_colorbar", None) is not None:
            continue
        labels = [ax.get_xlabel(), ax.get_ylabel()]
        if hasattr(ax, "get_zlabel"):
            labels.append(ax.get_zlabel())
        shared_x = ax.get_shared_x_axes().get_siblings(ax)
        for i, lab in enumerate(labels):
            if i == 0 and not lab and any(o.get_xlabel() for o in shared_x if o is not ax):
                continue  # a shared x axis labelled on its last panel
            if i == 0 and not lab and ax.get_xaxis().get_visible() and any(
                    UNIT.search(o.get_xlabel()) for o in fig.axes):
                continue
            assert UNIT.search(lab), f"axis label {lab!r} has no unit ({ax.get_title()!r})"
        data = [a for a in ax.lines if len(np.atleast_1d(a.get_xdata())) > 0]
        data += [c for c in ax.collections if isinstance(c, PolyCollection)]
        named = [_style(a) for a in data if not a.get_label().startswith("_")]
        named += [_style(h) for h in (ax.get_legend().legend_handles if ax.get_legend()
                                      else []) if isinstance(h, Line2D)]
        colours = {n[0] for n in named}
        styles = {(n[1], n[2]) for n in named}
        for a in data:
            # explained: its colour names it (a branch, a speed, a kind) and its line style
            # and marker are in the legend too (stable/unstable, ...)
            st = _style(a)
            ok = st in named or (st[0] in colours and (st[1], st[2]) in styles)
            if a.get_label().startswith("_") and not ok and not colorbar:
                raise AssertionError(f"unlabelled {type(a).__name__} {_style(a)} in "
                                     f"{ax.get_title()!r}")
        if ax.images:
            assert colorbar, f"an image without a colour bar in {ax.get_title()!r}"
    plt.close(fig)


def test_trajectory_figure():
    from vehstab.models import paper_case, simulate

    x0, u = paper_case(3)
    fig = simulate(x0, u, 1.0).plot(title="the paper's case 3")
    assert "case 3" in fig._suptitle.get_text() and "Tb = 600 N m" in fig._suptitle.get_text()
    check_figure(fig)


def test_bifurcation_figure():
    from vehstab.region import bifurcation_diagram

    fig = bifurcation_diagram(30.0, 0.015, 0.0, "Tb", (0.0, 400.0)).plot()
    ax = fig.axes[0]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "[N m]" in ax.get_title() and "fold" in legend and "stable" in legend
    counts = fig.axes[1].get_yticks()
    assert np.allclose(counts, np.round(counts))  # an equilibrium count has integer ticks
    check_figure(fig)


def test_phase_figure():
    from vehstab.region import phase_portrait

    check_figure(phase_portrait(30.0, 0.015, 400.0).plot())


@pytest.mark.slow
def test_region_figures():
    from vehstab.region import region_over_speed, stability_region
    from vehstab.region.plots import plot_region

    r30 = stability_region(30.0)
    check_figure(r30.plot())
    R = region_over_speed([30.0, 50.0])
    fig = plot_region(list(R.regions))
    assert any(getattr(a, "_colorbar", None) is not None for a in fig.axes)  # speeds
    check_figure(fig)
    fig = R.plot("3d")
    assert any(getattr(a, "_colorbar", None) is not None for a in fig.axes)
    assert "inner approximation (fit - margin)" in [t.get_text() for t in
                                                    fig.axes[0].get_legend().get_texts()]
    check_figure(fig)
