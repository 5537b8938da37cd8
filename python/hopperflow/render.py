"""Pictures of snapshots rendered by OVITO (``ovito`` on PyPI; its Tachyon ray tracer needs no
display, though OVITO 3.17 loads a Vulkan loader and driver at import: Debian's ``libvulkan1``
and ``mesa-vulkan-drivers``, which ``make setup`` installs as root).

:func:`render_tracers` draws the paper's Fig. 1 from the reproduction's ``tracers`` measurement:
side views of the tracer band at each recorded time, the first with every grain of a slab
through the axis (|y| < ``slab``) in grey, the later ones the band alone (only its positions
are recorded then), one panel per time in one PNG.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["available", "render_particles", "render_tracers"]

FloatArray = NDArray[np.float64]


def available() -> str | None:
    """None when OVITO imports, else why not."""
    try:
        import ovito  # noqa: F401
        from ovito.vis import TachyonRenderer  # noqa: F401
    except Exception as e:  # ImportError, or OSError from a missing Vulkan loader
        return f"{type(e).__name__}: {e}"
    return None


def render_particles(
    path: Path,
    x: FloatArray,
    radius: FloatArray,
    color: FloatArray,
    size: tuple[int, int] = (300, 600),
    box: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Path:
    """Render spheres (positions (N, 3), radii, RGB colours (N, 3) in [0, 1]) seen from -y
    (x to the right, z up) with OVITO's Tachyon renderer into ``path`` (PNG). ``box``: (lo, hi)
    of the box drawn as a thin outline, which the view frames; default the spheres' bounds."""
    from ovito.data import DataCollection
    from ovito.pipeline import Pipeline, StaticSource
    from ovito.vis import TachyonRenderer, Viewport

    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    if box is None:
        lo, hi = x.min(axis=0) - 1.0, x.max(axis=0) + 1.0
    else:
        lo, hi = np.asarray(box[0], dtype=np.float64), np.asarray(box[1], dtype=np.float64)
    data = DataCollection()
    cell = data.create_cell(np.column_stack([np.diag(hi - lo), lo]), pbc=(False, False, False))
    cell.vis.rendering_color = (0.55, 0.55, 0.55)  # the box's outline: the same scale in every view
    cell.vis.line_width = 0.08
    parts = data.create_particles(count=x.shape[0])
    parts.create_property("Position", data=x)
    parts.create_property("Radius", data=np.asarray(radius, dtype=np.float64))
    parts.create_property("Color", data=np.asarray(color, dtype=np.float64))
    pipeline = Pipeline(source=StaticSource(data=data))
    pipeline.add_to_scene()
    try:
        vp = Viewport(type=Viewport.Type.Front)
        vp.zoom_all(size=size)
        path.parent.mkdir(parents=True, exist_ok=True)
        vp.render_image(size=size, filename=str(path), background=(1.0, 1.0, 1.0), renderer=TachyonRenderer(antialiasing_samples=4))
    finally:
        pipeline.remove_from_scene()
    return path


def render_tracers(
    path: Path,
    x_all: FloatArray,
    tracer_rows: NDArray[np.int64],
    frames: Sequence[tuple[float, FloatArray]],
    *,
    radius: float,
    height: float,
    slab: float = 1.0,
    title: str = "",
) -> Path:
    """The tracer band at each time of ``frames`` ((time since the opening, (n_tracers, 3))),
    rendered by OVITO, side by side (see the module doc). ``x_all``: every grain at the first
    frame, ``tracer_rows`` the tracers' rows in it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt

    grey, red = np.array([0.72, 0.72, 0.72]), np.array([0.84, 0.15, 0.16])
    box = ([-radius - 0.5, -radius - 0.5, -1.0], [radius + 0.5, radius + 0.5, height])
    images: list[Any] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (_t, xt) in enumerate(frames):
            if k == 0:
                tag = np.zeros(x_all.shape[0], dtype=bool)
                tag[tracer_rows] = True
                keep = (np.abs(x_all[:, 1]) < slab) | tag
                xs = x_all[keep]
                col = np.where(tag[keep][:, None], red[None, :], grey[None, :])
            else:
                xs = np.asarray(xt, dtype=np.float64)
                col = np.broadcast_to(red, xs.shape).copy()
            png = Path(tmp) / f"frame{k}.png"
            render_particles(png, xs, np.full(xs.shape[0], 0.5), col, box=box)
            images.append(mpimg.imread(png))
    fig, axes = plt.subplots(1, len(images), figsize=(2.4 * len(images), 5.0), squeeze=False)
    for ax, img, (t, _) in zip(axes[0], images, frames, strict=True):
        ax.imshow(img)
        ax.set_title(f"t = {t:g} τ", fontsize=9)
        ax.axis("off")
    fig.suptitle(title or "tracer band (Fig. 1), rendered by OVITO (Tachyon)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
