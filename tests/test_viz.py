"""Plot helpers (issue 17, figures read at a glance): log-axis tick labels
measured on the drawn figure (matplotlib's text extents), not assumed."""

import pytest

from birefjax.viz import figure, plain_log_ticks, values_label


def _label_boxes(fig, ax):
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    lo, hi = ax.get_xlim()
    boxes = []
    for t in ax.xaxis.get_majorticklabels() + ax.xaxis.get_minorticklabels():
        x = t.get_position()[0]
        if t.get_visible() and t.get_text() and lo <= x <= hi:
            boxes.append(t.get_window_extent(r))
    return sorted(boxes, key=lambda b: b.x0)


def _overlaps(boxes):
    return any(a.x1 > b.x0 for a, b in zip(boxes, boxes[1:], strict=False))


@pytest.mark.parametrize("lim", [(0.3, 3.0), (0.5, 1.5), (0.1, 20.0), (1e-3, 1e3), (0.8, 1.1), (2.0, 60.0)])
def test_plain_log_ticks_labels_do_not_overlap(lim):
    """At fit.png's size (6 in wide) the r-axis labels never overlap, and
    there are at least two of them to read the scale from."""
    fig, ax = figure(figsize=(6, 2))
    ax.semilogx(list(lim), [1, 2])
    ax.set_xlim(*lim)
    plain_log_ticks(ax, "x")
    boxes = _label_boxes(fig, ax)
    assert len(boxes) >= 2, lim
    assert not _overlaps(boxes), lim


def test_default_log_labels_overlap_where_fit_png_did():
    """The detector is live: matplotlib's default labels of a one-decade log
    axis (0.3–3 mm) do overlap at this size, as in the issue's fit.png."""
    fig, ax = figure(figsize=(6, 2))
    ax.semilogx([0.3, 3.0], [1, 2])
    ax.set_xlim(0.3, 3.0)
    assert _overlaps(_label_boxes(fig, ax))


def test_values_label():
    assert values_label((0.014,)) == "0.014"
    assert values_label((0.7, 0.7, 0.7)) == "0.7"
    assert values_label((0.01, 0.02, 0.03)) == "(0.01, 0.02, 0.03)"
    assert values_label([0.05, 0.01, 0.02, 0.03]) == "0.01–0.05 (4 bands)"
