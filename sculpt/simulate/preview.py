"""preview.png: the target, the predicted carving and the deviation map, side by side.

Rendering is a small orthographic z-buffer rasteriser in numpy (triangles
bucketed by the size of their pixel bounding box, so each bucket is one
vectorised pass), shaded with interpolated vertex normals under a raking
light so that the grooves of the strokes stand out. The deviation map shows,
per pixel, the signed distance from the target point to the carved surface
sampled from the voxel field, in a diverging colour map with a scale bar:
warm where clay is left, cold where the tool cut below the target.
"""

from __future__ import annotations

import io

import numpy as np

from ..geometry.surface import vertex_normals
from .fidelity import untouched_text

CLAY = np.array([0.78, 0.60, 0.47])     #: base colour of the predicted carving: terracotta clay
TARGET = np.array([0.66, 0.70, 0.76])   #: base colour of the target: a cool grey, unlike clay

#: the views look along the cutting poses' mean incline axis when it is at least this long
#: (most poses lean one way); a shorter mean says the poses lean all round
MIN_MEAN_INCLINE = 0.35
#: elevation range of the views (deg): lower, the grooves hide behind the object's silhouette;
#: higher, a view from above flattens the relief; and the elevation when poses lean all round
ELEVATION_DEG = (20.0, 60.0)
DEFAULT_ELEVATION_DEG = 25.0

#: raking light: ambient, key and fill weights, specular weight and exponent (the grooves of
#: the strokes stand out in the key light's shadows; the fill keeps shadowed sides readable)
AMBIENT, KEY, FILL, SPECULAR, SHININESS = 0.28, 0.52, 0.25, 0.25, 40
#: shading of the deviation map, ambient and facing weights: its colours stay readable, the
#: shape still shows
DEVIATION_AMBIENT, DEVIATION_FACING = 0.55, 0.45
#: target the cell cannot reach: diagonal grey stripes over the deviation, this many pixels a
#: period (wide enough to read at preview size, narrow enough that the colour still shows)
HATCH_PX = 8
UNREACHABLE = np.array([0.45, 0.45, 0.50])

DPI = 100                 #: pixels per inch of the figure: sizes below are in pixels
SCALE_BAR_PX = 140        #: room right of the panels for the colour bar and its label
LEFT_PX = 10              #: margin left of the panels
MIN_PANEL_PX = 40         #: smallest panel, so that a tiny preview_px still draws
BOTTOM_PX = 40            #: margin below the last row
TITLE_PX = 58             #: band of the title line above the caption
CAPTION_GAP_PX = 25       #: gap between the caption and the panels
CAPTION_LINE_PX = {False: 15, True: 12}    #: height of a caption line (normal, small)
FIGURE_TEXT_PX = 330      #: width of one caption figure in 9 pt text
MAX_CAPTION_LINES = 3
#: a row is as tall as the object looks in its view, between these fractions of a panel
ROW_ASPECT = (0.4, 1.0)
SMALL_PX = 800            #: below this width the fonts are smaller
#: font sizes (pt), normal and small
FONT_PT = {"title": (12, 9), "caption": (9, 7), "panel": (11, 8), "view": (8, 6), "scale": (9, 7)}


def _pt(kind: str, small: bool) -> int:
    return FONT_PT[kind][1 if small else 0]


def camera(direction: np.ndarray) -> np.ndarray:
    """(3, 3) rows right, up, forward of an orthographic camera looking along -direction (z up)."""
    c = np.asarray(direction, dtype=np.float64)
    c = c / np.linalg.norm(c)
    fwd = -c
    ref = np.array([0.0, 0.0, 1.0]) if abs(fwd[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    right = np.cross(fwd, ref)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return np.stack([right, up, fwd])


def view_directions(incline: np.ndarray) -> list[np.ndarray]:
    """Two camera directions (from the object to the camera): where the tool mostly came
    from (the mean incline axis of the cutting poses), kept between 20 and 60 degrees of
    elevation, and the same turned half-way round the vertical."""
    m = incline.mean(axis=0) if len(incline) else np.zeros(3)
    horiz = np.hypot(m[0], m[1])
    # a vertical mean has no azimuth: the views then look from -y (the front) and +y
    az = np.arctan2(m[1], m[0]) if horiz > 1e-6 else -0.5 * np.pi
    el = np.arctan2(m[2], horiz) if np.linalg.norm(m) >= MIN_MEAN_INCLINE else np.radians(DEFAULT_ELEVATION_DEG)
    el = float(np.clip(el, np.radians(ELEVATION_DEG[0]), np.radians(ELEVATION_DEG[1])))
    out = []
    for a in (az, az + np.pi):
        out.append(np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)]))
    return out


def rasterise(XY: np.ndarray, depth: np.ndarray, F: np.ndarray, width: int, height: int,
              budget: int = 4_000_000):
    """Z-buffer of triangles given in pixel coordinates.

    Parameters
    ----------
    XY : (n, 2) vertex positions in pixels (x right, y down; pixel (i, j) has centre (j + .5, i + .5))
    depth : (n,) vertex depth (smaller is nearer)
    F : (m, 3) triangles

    Returns
    -------
    face : (height, width) int64 nearest face per pixel, -1 for background
    bary : (height, width, 3) barycentric coordinates of the pixel centre in that face
    """
    zbuf = np.full(width * height, np.inf)
    face = np.full(width * height, -1, dtype=np.int64)
    bary = np.zeros((width * height, 2))
    if len(F) == 0:
        return face.reshape(height, width), np.zeros((height, width, 3))
    T = XY[F]                                                     # (m, 3, 2)
    lo = np.floor(T.min(axis=1) - 0.5).astype(np.int64) + 1
    hi = np.floor(T.max(axis=1) - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    ok = np.all(hi >= lo, axis=1)
    size = np.max(hi - lo + 1, axis=1)
    bucket = np.where(ok, np.ceil(np.log2(np.maximum(size, 1))).astype(np.int64), -1)
    for b in np.unique(bucket[bucket >= 0]):
        k = 1 << int(b)
        fs = np.flatnonzero(bucket == b)
        oy, ox = np.divmod(np.arange(k * k), k)
        chunk = max(1, budget // (k * k))
        for s in range(0, len(fs), chunk):
            f = fs[s:s + chunk]
            px = lo[f, 0:1] + ox[None]
            py = lo[f, 1:2] + oy[None]
            valid = (px <= hi[f, 0:1]) & (py <= hi[f, 1:2])
            cx, cy = px + 0.5, py + 0.5
            a, bb, c = T[f, 0], T[f, 1], T[f, 2]
            area = (bb[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (bb[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
            good = np.abs(area) > 1e-12
            inv = np.where(good, 1.0 / np.where(good, area, 1.0), 0.0)[:, None]
            w1 = ((cx - a[:, 0:1]) * (c[:, 1:2] - a[:, 1:2]) - (cy - a[:, 1:2]) * (c[:, 0:1] - a[:, 0:1])) * inv
            w2 = ((bb[:, 0:1] - a[:, 0:1]) * (cy - a[:, 1:2]) - (bb[:, 1:2] - a[:, 1:2]) * (cx - a[:, 0:1])) * inv
            w0 = 1.0 - w1 - w2
            inside = valid & good[:, None] & (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
            if not inside.any():
                continue
            ti, ci = np.nonzero(inside)
            z = (w0[ti, ci] * depth[F[f[ti], 0]] + w1[ti, ci] * depth[F[f[ti], 1]]
                 + w2[ti, ci] * depth[F[f[ti], 2]])
            pix = py[ti, ci] * width + px[ti, ci]
            order = np.lexsort((z, pix))
            pix, z = pix[order], z[order]
            first = np.r_[True, pix[1:] != pix[:-1]]
            sel = order[first]
            pix, z = pix[first], z[first]
            near = z < zbuf[pix]
            pix, sel = pix[near], sel[near]
            zbuf[pix] = z[near]
            face[pix] = f[ti[sel]]
            bary[pix, 0] = w1[ti[sel], ci[sel]]
            bary[pix, 1] = w2[ti[sel], ci[sel]]
    bary3 = np.concatenate([1.0 - bary.sum(axis=1, keepdims=True), bary], axis=1)
    return face.reshape(height, width), bary3.reshape(height, width, 3)


class View:
    """An orthographic view: camera rows (3, 3), world bounds of the image, pixel size."""

    def __init__(self, direction: np.ndarray, points: np.ndarray, width: int, height: int, margin: float = 0.04):
        self.R = camera(direction)
        uv = points @ self.R[:2].T
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        span = hi - lo
        self.scale = (1.0 - 2 * margin) * min(width / max(span[0], 1e-9), height / max(span[1], 1e-9))
        self.centre = 0.5 * (lo + hi)
        self.width, self.height = width, height

    def project(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uv = V @ self.R[:2].T
        x = (uv[:, 0] - self.centre[0]) * self.scale + 0.5 * self.width
        y = -(uv[:, 1] - self.centre[1]) * self.scale + 0.5 * self.height
        return np.stack([x, y], axis=1), V @ self.R[2]

    def render(self, V: np.ndarray, F: np.ndarray):
        """Per pixel: face (H, W), world point (H, W, 3), unit normal (H, W, 3), mask (H, W)."""
        XY, depth = self.project(V)
        face, bary = rasterise(XY, depth, F, self.width, self.height)
        mask = face >= 0
        fi = np.where(mask, face, 0)
        tri = F[fi]                                                 # (H, W, 3)
        P = np.einsum("hwk,hwkd->hwd", bary, V[tri])
        vn = vertex_normals(V, F)
        N = np.einsum("hwk,hwkd->hwd", bary, vn[tri])
        N /= np.maximum(np.linalg.norm(N, axis=2, keepdims=True), 1e-12)
        return face, P, N, mask

    def shade(self, N: np.ndarray, mask: np.ndarray, base: np.ndarray) -> np.ndarray:
        """Raking-light shading (H, W, 3) in [0, 1], white background."""
        right, up, fwd = self.R
        key = -fwd + 0.9 * up - 0.7 * right
        key /= np.linalg.norm(key)
        fill = -fwd + 0.3 * right
        fill /= np.linalg.norm(fill)
        nd = np.clip(N @ key, 0.0, 1.0)
        nf = np.clip(N @ fill, 0.0, 1.0)
        half = key - fwd
        half /= np.linalg.norm(half)
        spec = np.clip(N @ half, 0.0, 1.0) ** SHININESS
        lum = AMBIENT + KEY * nd + FILL * nf
        img = np.clip(lum[..., None] * base[None, None] + SPECULAR * spec[..., None], 0.0, 1.0)
        img[~mask] = 1.0
        return img


def caption_lines(figures: dict, within_mm: float, width_px: int) -> list[str]:
    """The overall fidelity figures as at most :data:`MAX_CAPTION_LINES` lines of text."""
    o = figures
    if not o["area_cm2"] > 0:
        return ["no target surface to compare"]
    parts = [f"within {within_mm:g} mm: {100 * o['within_fraction']:.1f} % of {o['area_cm2']:.0f} cm^2",
             f"leftover mean {o['leftover_mean_mm']:.2f} mm, p95 {o['leftover_p95_mm']:.2f} mm",
             f"gouge max {o['gouge_max_mm']:.2f} mm",
             untouched_text(o, hatched=True),
             f"tool entries+exits {o['seam_events']} (most in one spot {o['seam_hotspot']})"]
    per_line = max(-(-len(parts) // MAX_CAPTION_LINES), int(width_px // FIGURE_TEXT_PX))
    return ["   ".join(parts[i:i + per_line]) for i in range(0, len(parts), per_line)]


def row_heights(dirs: list[np.ndarray], points: np.ndarray, panel: int) -> list[int]:
    """Pixel height of each view's row: the height the points (n, 3) span in that view for a
    panel ``panel`` pixels wide, within :data:`ROW_ASPECT` of the panel."""
    heights = []
    for d in dirs:
        uv = points @ camera(d)[:2].T
        span = uv.max(axis=0) - uv.min(axis=0)
        heights.append(int(round(panel * float(np.clip(span[1] / max(span[0], 1e-9), *ROW_ASPECT)))))
    return heights


def row_images(view: View, target_V, target_F, carved_V, carved_F, deviation, norm, cmap, unreachable=None):
    """The three (H, W, 3) images of one view: the target, the predicted carving, and the
    deviation of the visible target points (warm = clay left above the target), or, where
    ``deviation`` is a :class:`CutSpeedColours`, their cut speed's class; the faces
    ``unreachable`` (F,) bool marks are hatched in the third panel."""
    ft, Pt, Nt, mt = view.render(target_V, target_F)
    img_t = view.shade(Nt, mt, TARGET)
    _, _, Nc, mc = view.render(carved_V, carved_F)
    img_c = view.shade(Nc, mc, CLAY)
    dev = np.zeros(mt.shape)
    dev[mt] = deviation.value(Pt[mt]) if isinstance(deviation, CutSpeedColours) else -deviation(Pt[mt]) * 1e3
    lum = DEVIATION_AMBIENT + DEVIATION_FACING * np.clip(Nt @ (-view.R[2]), 0.0, 1.0)
    img_d = cmap(norm(dev))[..., :3] * lum[..., None]
    if unreachable is not None:
        y, x = np.indices(mt.shape)
        hatch = mt & np.asarray(unreachable, bool)[np.where(mt, ft, 0)] & ((x + y) % HATCH_PX < HATCH_PX // 2)
        img_d[hatch] = UNREACHABLE
    img_d[~mt] = 1.0
    return img_t, img_c, img_d


class CutSpeedColours:
    """The third panel's colours by cut speed: ``field`` (points (N, 3) -> speed m/s, NaN where
    not cut; :class:`sculpt.simulate.cut_speed.CutSpeedField`) against the window [v_min, v_max]
    (m/s): below, inside, above it, or not cut."""

    NAMES = ("below", "inside", "above", "not cut")
    COLOURS = ("#3b6fb6", "#4dac26", "#d7301f", "#d9d9d9")

    def __init__(self, field, v_min: float, v_max: float):
        self.field, self.v_min, self.v_max = field, v_min, v_max

    def value(self, P: np.ndarray) -> np.ndarray:
        from .cut_speed import speed_class

        return speed_class(self.field(P), self.v_min, self.v_max).astype(np.float64)

    def scale(self):
        """(norm, cmap) of the four classes."""
        from matplotlib import colors

        return colors.BoundaryNorm(np.arange(-0.5, 4.0), 4), colors.ListedColormap(self.COLOURS)

    def label(self) -> str:
        return f"cut speed against the window {self.v_min * 1e3:g}-{self.v_max * 1e3:g} mm/s"


def _draw_row(fig, images, d: np.ndarray, first_row: bool, y0: float, ph: int, panel: int,
              width_px: int, fig_h: float, small: bool, third: str = "deviation") -> None:
    """One row of panels at figure height y0 (fraction), with its view's azimuth and elevation."""
    for c, (img, name) in enumerate(zip(images, ("target", "predicted carving", third))):
        ax = fig.add_axes([(LEFT_PX + c * panel) / width_px, y0, panel / width_px, ph / (fig_h * DPI)])
        ax.imshow(img, interpolation="lanczos" if c < 2 else "nearest")
        ax.set_axis_off()
        if first_row:
            ax.set_title(name, fontsize=_pt("panel", small))
    az = np.degrees(np.arctan2(d[1], d[0]))
    el = np.degrees(np.arcsin(np.clip(d[2], -1, 1)))
    fig.text((LEFT_PX + 4) / width_px, y0 + 4 / (fig_h * DPI), f"view az {az:.0f} deg, el {el:.0f} deg",
             fontsize=_pt("view", small), color="0.35")


def _draw_header(fig, norm, cmap, title: str, lines: list[str], header: int, panel: int, width_px: int,
                 fig_h: float, small: bool, speed: CutSpeedColours | None = None) -> None:
    """The colour bar right of the panels, the title and the caption above them."""
    from matplotlib import cm

    top = 1.0 - header / (fig_h * DPI)
    cax = fig.add_axes([(LEFT_PX + 3 * panel + 20) / width_px, 0.08, 16 / width_px, top - 0.1])
    cb = fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax)
    cb.ax.tick_params(labelsize=_pt("scale", small))
    if speed is None:
        cb.set_label("clay left above target (+) / cut below it (-), mm", fontsize=_pt("scale", small))
    else:
        cb.set_ticks(np.arange(4.0))
        cb.set_ticklabels(list(CutSpeedColours.NAMES))
        cb.set_label(speed.label(), fontsize=_pt("scale", small))
    fig.text(0.5, 1.0 - 24 / (fig_h * DPI), title, ha="center", va="center", fontsize=_pt("title", small))
    fig.text(0.5, 1.0 - 44 / (fig_h * DPI), "\n".join(lines), ha="center", va="top",
             fontsize=_pt("caption", small), color="0.2", linespacing=1.3)


def render_preview(target_V: np.ndarray, target_F: np.ndarray, carved_V: np.ndarray, carved_F: np.ndarray,
                   deviation, incline: np.ndarray, figures: dict, title: str, width_px: int,
                   scale_mm: float, within_mm: float, unreachable: np.ndarray | None = None,
                   cut_speed: CutSpeedColours | None = None) -> bytes:
    """The preview picture as PNG bytes; the same arguments give the same bytes.

    Parameters
    ----------
    target_V, target_F, carved_V, carved_F : the two meshes (m)
    deviation : callable, world points (N, 3) -> signed distance to the carved surface (m)
    incline : (M, 3) incline axes of the cutting tool poses (to choose the views)
    figures : the overall fidelity figures (shown under the title)
    title : first line of the picture (the design's name and what was simulated, no file path,
        so that the picture does not depend on where it is written)
    width_px : image width (cell.json ``simulate.preview_px``)
    scale_mm : half-range of the deviation colour scale (mm)
    within_mm : the fidelity threshold (for the caption)
    unreachable : (F,) bool, target faces the reach map says the cell cannot reach (hatched), or None
    cut_speed : the third panel shows the cut speed's class instead of the deviation
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors

    dirs = view_directions(incline)
    panel = max(MIN_PANEL_PX, (width_px - SCALE_BAR_PX) // 3)
    lines = caption_lines(figures, within_mm, width_px)
    small = width_px < SMALL_PX
    header = TITLE_PX + CAPTION_LINE_PX[small] * len(lines) + CAPTION_GAP_PX
    both = np.vstack([target_V, carved_V]) if len(carved_V) else target_V
    heights = row_heights(dirs, both, panel)
    fig_h = (sum(heights) + header + BOTTOM_PX) / DPI
    fig = plt.figure(figsize=(width_px / DPI, fig_h), dpi=DPI)
    if cut_speed is None:
        norm, cmap = colors.Normalize(vmin=-scale_mm, vmax=scale_mm), matplotlib.colormaps["RdBu_r"]
    else:
        norm, cmap = cut_speed.scale()
    shown = deviation if cut_speed is None else cut_speed
    for r, d in enumerate(dirs):
        view = View(d, both, panel, heights[r])
        images = row_images(view, target_V, target_F, carved_V, carved_F, shown, norm, cmap, unreachable)
        y0 = 1.0 - (header + sum(heights[:r + 1])) / (fig_h * DPI)
        _draw_row(fig, images, d, r == 0, y0, heights[r], panel, width_px, fig_h, small,
                  "deviation" if cut_speed is None else "cut speed")
    _draw_header(fig, norm, cmap, title, lines, header, panel, width_px, fig_h, small, cut_speed)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
