"""Plot helpers (the only library module that imports matplotlib).

Figures are saved atomically with the run's provenance in the PNG metadata.
"""

import json
import math

from .atomic import atomic_path


def figure(*args, **kwargs):
    """``plt.subplots`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def savefig(fig, path, *, metadata: dict | None = None, dpi: int = 120):
    """Save ``fig`` to ``path`` atomically; ``metadata`` goes into the PNG text
    chunks as JSON (``birefjax``). Closes the figure."""
    import matplotlib.pyplot as plt

    meta = {"Software": "birefjax"}
    if metadata:
        meta["Description"] = json.dumps(metadata, default=str)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", metadata=meta, format=str(path).rsplit(".", 1)[-1])
    plt.close(fig)
    return path


def values_label(values) -> str:
    """A per-band value for a title: ``0.014`` when all bands agree, ``(0.01,
    0.02, 0.03)`` for up to three, ``0.01–0.05 (12 bands)`` beyond."""
    v = [float(x) for x in values]
    if len(set(v)) == 1:
        return f"{v[0]:g}"
    if len(v) <= 3:
        return "(" + ", ".join(f"{x:g}" for x in v) + ")"
    return f"{min(v):g}–{max(v):g} ({len(v)} bands)"


def plain_log_ticks(ax, axis: str = "x"):
    """Label a log axis with plain numbers (``0.3``, ``1``, ``20``) that never
    overlap: decades only when the axis spans more than two decades, 1, 2 and
    5 × 10^k up to two, 1, 2, 3, 5 × 10^k up to 1.2, every integer multiple
    below half a decade;
    unlabelled minor ticks at the other multiples. Call after plotting (the
    span is read from the axis limits)."""
    import numpy as np
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    lo, hi = sorted(ax.get_xlim() if axis == "x" else ax.get_ylim())
    span = math.log10(hi / lo) if lo > 0 and hi > 0 else 10.0
    if span > 2:
        subs = (1.0,)
    elif span > 1.2:
        subs = (1.0, 2.0, 5.0)
    elif span >= 0.5:
        subs = (1.0, 2.0, 3.0, 5.0)
    else:
        subs = tuple(np.arange(1.0, 10.0))
    a = ax.xaxis if axis == "x" else ax.yaxis
    a.set_major_locator(LogLocator(base=10, subs=subs))
    a.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    a.set_minor_locator(LogLocator(base=10, subs=tuple(np.arange(2.0, 10.0))))
    a.set_minor_formatter(NullFormatter())
