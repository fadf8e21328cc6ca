"""The reach map's picture: the target's faces coloured by reason, from four sides (two from above,
two from below, where the unreachable faces of an all-round target mostly are), with a legend
and the area per reason."""

from __future__ import annotations

import io

import numpy as np

from ..simulate.preview import DEVIATION_AMBIENT, DEVIATION_FACING, DPI, View
from .reasons import REASON_COLOURS, REASONS

#: camera azimuth and elevation (deg) of the four panels
VIEWS_DEG = ((-60.0, 30.0), (120.0, 30.0), (30.0, -40.0), (210.0, -40.0))
PANEL_PX = 360            #: side of one panel
LEGEND_PX = 230           #: room right of the panels for the legend
HEADER_PX = 60            #: band of the title and the caption above the panels


def _direction(az_deg: float, el_deg: float) -> np.ndarray:
    a, e = np.radians(az_deg), np.radians(el_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def panel_image(V: np.ndarray, F: np.ndarray, reason: np.ndarray, direction: np.ndarray, size: int) -> np.ndarray:
    """(size, size, 3) image of the mesh seen from ``direction``, faces in their reason's colour,
    lit from the camera so that the shape shows; white background."""
    view = View(direction, V, size, size)
    face, _, N, mask = view.render(V, F)
    lum = DEVIATION_AMBIENT + DEVIATION_FACING * np.clip(N @ (-view.R[2]), 0.0, 1.0)
    img = REASON_COLOURS[reason[np.where(mask, face, 0)]] * lum[..., None]
    img[~mask] = 1.0
    return img


def render_reach(V: np.ndarray, F: np.ndarray, reason: np.ndarray, fractions: dict, title: str) -> bytes:
    """PNG bytes of the picture (the same arguments give the same bytes): mesh V (n, 3), F (m, 3),
    reason codes (m,), ``fractions`` (reason name -> area fraction), a title line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    reason = np.asarray(reason, dtype=np.int64)
    width, height = 2 * PANEL_PX + LEGEND_PX, 2 * PANEL_PX + HEADER_PX
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    for k, (az, el) in enumerate(VIEWS_DEG):
        row, col = divmod(k, 2)
        ax = fig.add_axes([col * PANEL_PX / width, (1 - row) * PANEL_PX / height, PANEL_PX / width, PANEL_PX / height])
        ax.imshow(panel_image(V, F, reason, _direction(az, el), PANEL_PX), interpolation="nearest")
        ax.set_axis_off()
        ax.text(6, PANEL_PX - 8, f"view az {az:.0f} deg, el {el:.0f} deg", fontsize=7, color="0.35")
    handles = [Patch(facecolor=REASON_COLOURS[k], label=f"{name.replace('_', ' ')}: {100 * fractions[name]:.1f} %")
               for k, name in enumerate(REASONS) if name != "pedestal_join" or fractions[name] > 0]
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(2 * PANEL_PX / width, 0.5), fontsize=9,
               frameon=False, title="area by reason", title_fontsize=9)
    fig.text(0.5, 1.0 - 22 / height, title, ha="center", va="center", fontsize=12)
    fig.text(0.5, 1.0 - 44 / height, f"reachable: {100 * fractions['reachable']:.1f} % of the target's area",
             ha="center", va="center", fontsize=9, color="0.2")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
