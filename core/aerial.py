"""Aerial image -> field map: find the taped field, rectify it, grid it, find subfields."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import FieldNotFoundError, InputError
from core.grid import Cell, Clearance, FieldMap, Pose, Subfield
from core.marker import find_robot
from core.pinch import find_pinch_points


@dataclass(frozen=True)
class AerialParams:
    """The parameters of the aerial pipeline (paper, section V)."""

    field_mm: tuple[float, float] = (2000.0, 1600.0)
    """(width, height) of the field's inner rectangle, inside the tape."""
    cell_mm: float = 50.0
    robot_mm: float = 160.0
    """Diameter of the robot's footprint disc (Firebird V)."""
    min_white: float = 0.5
    """A cell is navigable when at least this fraction of its pixels is path (white)."""
    threshold: int | None = None
    """Binary threshold on the blurred (and flattened) grey image; None means Otsu."""
    mm_per_px: float = 5.0
    """Resolution of the rectified image."""
    dock_mm: tuple[float, float] | None = None
    """The robot's dock (x, y) in field mm; used as its pose when no marker is seen."""
    dock_heading_deg: float = 90.0
    """The robot's heading at the dock (90: facing the top of the map)."""
    clearance_mm: float = 5.0
    """Extra margin kept between the robot's footprint and anything not path.

    Absorbs the map's own error at the path's edge (about a pixel: light clods of
    soil read as path), so that a footprint the map says fits really does.
    """
    blur_mm: float = 5.0
    """Sigma of the Gaussian blur before thresholding, in field mm (0: none)."""
    flatten_mm: float = 500.0
    """Radius over which uneven light is evened out before thresholding (0: off).

    Must exceed the distance from the middle of the largest soil region to the path.
    """
    tape_ratio: float = 0.45
    """Tape pixels are darker than this fraction of the brightest pixels near them."""
    min_field_frac: float = 0.02
    """The field must cover at least this fraction of the image."""
    marker_id: int | None = None
    """The robot's ArUco id (DICT_4X4_50); None takes the largest marker seen."""
    marker_mm_per_px: float = 2.0
    """Resolution of the rectified image the marker is looked for in."""
    edge_overhang_mm: float | None = None
    """How far beyond the field's edge the ground is ground the robot may cover: the tape.

    The footprint plus `clearance_mm` must stay within it, so the footprint itself may
    overhang the edge by this less the clearance. None: the tape's width as measured in
    the photo; 0: the field's edge is a wall (the footprint keeps the clearance inside).
    """


@dataclass(frozen=True)
class AerialAnalysis:
    """A field map with the intermediate images it was built from (for checks and debugging)."""

    map: FieldMap
    rectified: np.ndarray
    """Grey field image at `mm_per_px`, top-left inner corner at pixel (0, 0)."""
    white: np.ndarray
    """uint8 path mask (255 path) of `rectified`, with the robot's footprint painted in."""
    threshold: float
    """The binary threshold that was used (Otsu's or the given one)."""
    homography: np.ndarray
    """3x3 matrix taking source image pixels to field millimetres."""
    robot_source: str | None = None
    """Where `map.robot` comes from: `marker`, `dock` (configured, no marker seen) or None."""
    tape_mm: float | None = None
    """The tape's width as measured in the photo (None when it could not be measured)."""
    edge_overhang_mm: float = 0.0
    """The edge overhang the map was built with (`AerialParams.edge_overhang_mm`, resolved)."""


# The field is looked for on a copy whose long side is about this many pixels.
_FIND_LONG_SIDE = 1400
# The stricter reading of tape darkness, as a fraction of `tape_ratio`.
_STRICT_TAPE = 0.6


def build_field_map(image_bgr: np.ndarray, params: AerialParams = AerialParams()) -> FieldMap:
    """The navigable grid, subfields, robot and dock seen in an aerial image of the field."""
    return analyse_field(image_bgr, params).map


def analyse_field(image_bgr: np.ndarray, params: AerialParams = AerialParams()) -> AerialAnalysis:
    """`build_field_map` with its intermediate images."""
    _check_params(params)
    image = _check_image(image_bgr)
    scale = max(1, round(max(image.shape[:2]) / _FIND_LONG_SIDE))
    small_grey, small_value = _grey_and_value(_downscale(image, scale))
    corners_small = find_field_quad(small_value, params)
    corners = (corners_small + 0.5) * scale - 0.5
    corners = order_corners(corners, params.field_mm)

    w_mm, h_mm = params.field_mm
    cols = max(1, math.ceil(w_mm / params.cell_mm - 1e-9))
    rows = max(1, math.ceil(h_mm / params.cell_mm - 1e-9))
    mpp = params.mm_per_px
    size = (round(cols * params.cell_mm / mpp), round(rows * params.cell_mm / mpp))
    if _resolves(scale, corners, params.field_mm, mpp):
        src, src_scale = small_grey, scale
    else:
        src, src_scale = _grey(image), 1
    rectified = _rectify(src, (corners + 0.5) / src_scale - 0.5, params.field_mm, mpp, size)

    field_px = (min(size[0], round(w_mm / mpp)), min(size[1], round(h_mm / mpp)))
    white, threshold = path_mask(rectified, params, field_px)
    small_corners = (corners + 0.5) / scale - 0.5
    tape_mm = measure_tape_mm(small_value, small_corners, params.field_mm)
    overhang = params.edge_overhang_mm
    if overhang is None:
        overhang = tape_mm if tape_mm is not None else 0.0

    robot = _find_robot_pose(image, corners, params)
    source = "marker" if robot is not None else None
    stand = robot
    if stand is None and params.dock_mm is not None:
        stand = Pose(params.dock_mm[0], params.dock_mm[1], params.dock_heading_deg)
    if stand is not None:
        # The robot (and its marker) hides the path under it: it stands on path.
        centre = (round(stand.x_mm / mpp - 0.5), round(stand.y_mm / mpp - 0.5))
        radius = round(params.robot_mm / 2.0 / mpp + 1.0)
        cv2.circle(white, centre, radius, 255, -1)
        white[field_px[1] :, :] = 0
        white[:, field_px[0] :] = 0

    clearance = clearance_px(white, math.floor(overhang / mpp + 1e-6), field_px)
    navigable = navigable_cells(white, params, (rows, cols), clearance)
    free_fine = centre_may_stand(clearance, params)
    if stand is not None:
        # Where the robot stands it fits, even when its cell's centre lies nearer the
        # soil or tape than the robot itself: plans must be able to start there.
        here = (math.floor(stand.y_mm / params.cell_mm), math.floor(stand.x_mm / params.cell_mm))
        if 0 <= here[0] < rows and 0 <= here[1] < cols:
            navigable[here] = True
    soil, subfields = find_subfields(white, navigable, params, field_px)
    dock = _dock(navigable, params)
    layer = Clearance(
        mm=np.maximum(clearance - 0.5, 0.0).astype(np.float32) * np.float32(mpp),
        mm_per_px=float(mpp),
        robot_mm=float(params.robot_mm),
        clearance_mm=float(params.clearance_mm),
        edge_overhang_mm=float(overhang),
    )
    if robot is None and params.dock_mm is not None:
        robot = Pose(params.dock_mm[0], params.dock_mm[1], params.dock_heading_deg)
        source = "dock"
    fmap = FieldMap(
        navigable=navigable,
        cell_mm=float(params.cell_mm),
        field_mm=(float(w_mm), float(h_mm)),
        subfields=subfields,
        soil=soil,
        robot=robot,
        dock=dock,
        corners_px=corners,
        free_fine=free_fine,
        fine_mm_per_px=float(mpp),
        clearance=layer,
        pinch_points=find_pinch_points(
            navigable, layer, float(params.cell_mm), (float(w_mm), float(h_mm))
        ),
    )
    homography = cv2.getPerspectiveTransform(
        corners.astype(np.float32),
        np.array([[0, 0], [w_mm, 0], [w_mm, h_mm], [0, h_mm]], np.float32),
    )
    return AerialAnalysis(
        fmap, rectified, white, threshold, homography, source, tape_mm, float(overhang)
    )


def _check_params(p: AerialParams) -> None:
    w, h = p.field_mm
    if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
        raise InputError(f"field size must be positive, got {w:g} x {h:g} mm")
    if not p.mm_per_px > 0:
        raise InputError(f"mm per pixel must be positive, got {p.mm_per_px:g}")
    if not p.cell_mm >= p.mm_per_px:
        raise InputError(
            f"cell size {p.cell_mm:g} mm must be at least the {p.mm_per_px:g} mm of one pixel"
        )
    if not p.robot_mm >= 0:
        raise InputError(f"robot diameter must not be negative, got {p.robot_mm:g} mm")
    if not 0.0 <= p.min_white <= 1.0:
        raise InputError(f"min white fraction must be within 0..1, got {p.min_white:g}")
    if p.threshold is not None and not 0 <= p.threshold <= 255:
        raise InputError(f"threshold must be within 0..255, got {p.threshold}")
    if not p.robot_mm / 2.0 + p.clearance_mm >= 0:
        raise InputError(f"clearance {p.clearance_mm:g} mm is more negative than the robot radius")
    if not (p.blur_mm >= 0 and p.flatten_mm >= 0):
        raise InputError("blur and flatten radii must not be negative")
    if not 0.0 < p.tape_ratio < 1.0:
        raise InputError(f"tape ratio must be within 0..1, got {p.tape_ratio:g}")
    if not 0.0 < p.min_field_frac < 1.0:
        raise InputError(f"min field fraction must be within 0..1, got {p.min_field_frac:g}")
    if not p.marker_mm_per_px > 0:
        raise InputError(f"marker mm per pixel must be positive, got {p.marker_mm_per_px:g}")
    if p.edge_overhang_mm is not None and not (
        p.edge_overhang_mm >= 0 and math.isfinite(p.edge_overhang_mm)
    ):
        raise InputError(f"edge overhang must not be negative, got {p.edge_overhang_mm:g} mm")
    if (w / p.mm_per_px) * (h / p.mm_per_px) > 64e6:
        raise InputError(f"{p.mm_per_px:g} mm per pixel is too fine for a {w:g} x {h:g} mm field")


def _check_image(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.size == 0 or image.dtype != np.uint8:
        raise InputError("the aerial image must be a non-empty 8-bit image")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4)):
        return image
    raise InputError(f"the aerial image has an unsupported shape {image.shape}")


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image
    code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
    return cv2.cvtColor(image, code)


def _grey_and_value(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Luma (for path vs soil) and the brightest channel (for tape vs brown soil)."""
    if image.ndim == 2:
        return image, image
    b, g, r = cv2.split(image)[:3]
    return _grey(image), cv2.max(cv2.max(b, g), r)


def _downscale(image: np.ndarray, scale: int) -> np.ndarray:
    if scale == 1:
        return image
    h, w = image.shape[:2]
    # Area averaging costs four times bilinear on big colour photos; the blur that
    # follows takes the noise bilinear sampling leaves.
    method = cv2.INTER_AREA if scale == 2 else cv2.INTER_LINEAR
    return cv2.resize(image, (w // scale, h // scale), interpolation=method)


def find_field_quad(value: np.ndarray, params: AerialParams = AerialParams()) -> np.ndarray:
    """(4, 2) image corners of the largest tape-enclosed quadrilateral, in outline order.

    `value` is the image's brightest channel per pixel (black tape is dark in all
    three, brown soil is not). Raises `FieldNotFoundError` when no closed,
    four-sided taped region is in view.
    """
    value = cv2.GaussianBlur(value, (5, 5), 0)
    # Which region is the field is decided on a half-size copy (four times fewer
    # pixels to label); where its edges are, on `value` itself.
    half = 2 if max(value.shape[:2]) > 1000 else 1
    topo = value
    if half > 1:
        h, w = value.shape[:2]
        topo = cv2.resize(value, (w // half, h // half), interpolation=cv2.INTER_AREA)
    ratio = _ratio_to_local_white(topo)
    # Two readings of "dark": the configured one, and a stricter one under which dark
    # (wet) soil next to bright path is not taken for tape. The stricter one wins
    # only when it finds a clearly bigger field: then the configured one took soil
    # for tape and found a region inside the field. Otherwise the stricter one has
    # at best the same field, at worst a ring opened where blur thins the tape.
    best, best_area = None, 0.0
    for limit in (params.tape_ratio, _STRICT_TAPE * params.tape_ratio):
        dark = cv2.compare(ratio, round(255 * limit), cv2.CMP_LT)
        quad = _largest_enclosed_quad(dark, params.min_field_frac)
        if quad is not None:
            area = abs(cv2.contourArea(quad.astype(np.float32)))
            if area > best_area * 1.25:
                best, best_area = quad, area
    if best is not None:
        best = (best + 0.5) * half - 0.5
        edges = _edge_quad(value, best)
        return edges if edges is not None else best
    raise FieldNotFoundError(
        "no field found: no closed region bounded by dark tape is fully in view "
        "(check that the whole taped boundary is in the picture and darker than the soil)"
    )


def _largest_enclosed_quad(dark: np.ndarray, min_field_frac: float) -> np.ndarray | None:
    h, w = dark.shape
    dark = cv2.morphologyEx(dark, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    inside = cv2.bitwise_not(dark)
    _n, labels, stats, _centroids = cv2.connectedComponentsWithStats(inside, connectivity=4)
    min_area = min_field_frac * h * w
    x0, y0, bw, bh, area = (stats[:, i] for i in range(5))
    enclosed = (x0 > 0) & (y0 > 0) & (x0 + bw < w) & (y0 + bh < h) & (area >= min_area)
    for k in np.argsort(-area):
        if not enclosed[k] or k == 0:  # label 0 is the tape (and all that is dark)
            continue
        crop = (labels[y0[k] : y0[k] + bh[k], x0[k] : x0[k] + bw[k]] == k).astype(np.uint8)
        quad = _quad_of_region(crop, float(area[k]))
        if quad is not None:
            return quad + np.array([x0[k], y0[k]], np.float64)
    return None


def _ratio_to_local_white(value: np.ndarray) -> np.ndarray:
    """uint8 brightness as a fraction (x 255) of the brightest pixels around it."""
    h, w = value.shape
    step = max(1, max(h, w) // 200)
    tiny = cv2.resize(value, (max(1, w // step), max(1, h // step)), interpolation=cv2.INTER_AREA)
    k = 2 * max(1, max(tiny.shape) // 24) + 1
    local = cv2.dilate(tiny, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    local = cv2.GaussianBlur(local, (0, 0), k / 3.0)
    local = cv2.resize(local, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.divide(value, cv2.max(local, 1), scale=255.0)


def _quad_of_region(mask: np.ndarray, area: float) -> np.ndarray | None:
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    contour = max(contours, key=cv2.contourArea)
    # Clutter on the field touching the tape dents the region inwards; its hull does not.
    hull = cv2.convexHull(contour)
    perimeter = cv2.arcLength(hull, True)
    approx = None
    for eps in (0.01, 0.02, 0.03, 0.05, 0.08):
        approx = cv2.approxPolyDP(hull, eps * perimeter, True)
        if len(approx) <= 4:
            break
    if approx is None or len(approx) != 4:
        return None
    quad = approx.reshape(4, 2).astype(np.float64)
    quad_area = abs(cv2.contourArea(quad.astype(np.float32)))
    if quad_area <= 0 or area / quad_area < 0.6:
        return None
    refined = _refine_quad(quad, contour.reshape(-1, 2).astype(np.float64))
    return refined if refined is not None else quad


def _refine_quad(quad: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """Corners from straight lines fitted to each side's boundary pixels (sub-pixel).

    Refitted a few times on the pixels near the previous lines, so that dents (dark
    clutter touching the tape, a cut corner of the first outline) drop out.
    """
    corners = quad
    for tol_scale in (0.01, 0.004, 0.0):
        refined = _fit_sides(corners, points, tol_scale)
        if refined is None:
            return None
        corners = refined
    size = float(np.linalg.norm(np.ptp(quad, axis=0)))
    if np.max(np.linalg.norm(corners - quad, axis=1)) > 0.05 * size:
        return None
    return corners


def _fit_sides(quad: np.ndarray, points: np.ndarray, tol_scale: float) -> np.ndarray | None:
    centre = quad.mean(axis=0)
    lines = []
    for i in range(4):
        a, b = quad[i], quad[(i + 1) % 4]
        length = float(np.linalg.norm(b - a))
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        rel = points - a
        t = rel @ d / length
        off = rel @ n
        tol = max(2.0, tol_scale * length)
        sel = points[(t > 0.05) & (t < 0.95) & (np.abs(off) < tol)]
        if len(sel) < 10:
            return None
        vx, vy, x, y = cv2.fitLine(sel.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        direction = np.array([vx, vy], np.float64)
        normal = np.array([-vy, vx], np.float64)
        p = np.array([x, y], np.float64)
        # Boundary pixel centres lie half a pixel inside the edge between field and tape;
        # lines are kept through the pixel centres until the last fit.
        if (p - centre) @ normal < 0:
            normal = -normal
        lines.append((p + (0.5 * normal if tol_scale == 0.0 else 0.0), direction))
    return _intersect_sides(lines)


def _intersect_sides(lines: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """The four corners where consecutive side lines (point, direction) meet; None when two
    neighbouring sides are parallel."""
    corners = []
    for i in range(4):
        p1, d1 = lines[i - 1]
        p2, d2 = lines[i]
        m = np.array([d1, -d2]).T
        if abs(np.linalg.det(m)) < 1e-9:
            return None
        s, _t = np.linalg.solve(m, p2 - p1)
        corners.append(p1 + s * d1)
    return np.array(corners)


# Intensity profiles across each side: from this far out (into the tape) to this far in.
_PROFILE_OUT_PX = 4.0
_PROFILE_IN_PX = 6.0
_PROFILE_STEP_PX = 0.25
_MIN_CONTRAST = 20.0


def _edge_quad(value: np.ndarray, quad: np.ndarray) -> np.ndarray | None:
    """Corners from the tape's inner edge located to sub-pixel precision along each side.

    Across every pixel of a side, the edge is where the brightness crosses halfway
    between the tape (darkest just outside) and the field (just inside): a local
    level, so dark soil, bright path, light gradients and the threshold used to
    find the field do not move it. Profiles without that contrast (dark clutter
    against the tape inside) are left out; a robust line goes through the rest.
    """
    centre = quad.mean(axis=0)
    offsets = np.arange(-_PROFILE_OUT_PX, _PROFILE_IN_PX + 1e-9, _PROFILE_STEP_PX)
    inner = offsets >= _PROFILE_IN_PX - 3.0
    outer = offsets <= 0.0
    lines = []
    for i in range(4):
        a, b = quad[i], quad[(i + 1) % 4]
        length = float(np.linalg.norm(b - a))
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        if (centre - a) @ n < 0:
            n = -n  # n points into the field
        t = np.arange(0.05 * length, 0.95 * length, 1.0)
        base = a + t[:, None] * d
        pts = base[:, None, :] + offsets[None, :, None] * n[None, None, :]
        prof = cv2.remap(
            value,
            pts[..., 0].astype(np.float32),
            pts[..., 1].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(np.float32)
        lo = prof[:, outer].min(axis=1)
        hi = np.median(prof[:, inner], axis=1)
        mid = (lo + hi) / 2.0
        below = prof < mid[:, None]
        # The edge: the last sample below halfway, walking out from the field's side.
        rev = below[:, ::-1]
        last = len(offsets) - 1 - np.argmax(rev, axis=1)
        ok = (hi - lo >= _MIN_CONTRAST) & rev.any(axis=1) & (last < len(offsets) - 1)
        if ok.sum() < 10:
            return None
        rows = np.flatnonzero(ok)
        j = last[rows]
        v0, v1 = prof[rows, j], prof[rows, j + 1]
        frac = (mid[rows] - v0) / np.maximum(v1 - v0, 1e-6)
        where = offsets[j] + np.clip(frac, 0.0, 1.0) * _PROFILE_STEP_PX
        edge = base[rows] + where[:, None] * n[None, :]
        vx, vy, x, y = cv2.fitLine(edge.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        lines.append((np.array([x, y], np.float64), np.array([vx, vy], np.float64)))
    out = _intersect_sides(lines)
    if out is None:
        return None
    if np.max(np.linalg.norm(out - quad, axis=1)) > 3.0 * _PROFILE_IN_PX:
        return None
    return out


def order_corners(quad: np.ndarray, field_mm: tuple[float, float]) -> np.ndarray:
    """The quad's corners as the field's top-left, top-right, bottom-right, bottom-left.

    Clockwise on screen; the first side is one of the pair whose length matches the
    field's width, and of the candidates the one whose middle is highest in the image.
    """
    q = np.asarray(quad, np.float64).reshape(4, 2)
    x, y = q[:, 0], q[:, 1]
    if np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
        q = q[::-1]
    sides = np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1)
    want = math.log(field_mm[0] / field_mm[1])
    scores = []
    for k in range(4):
        horizontal = sides[k] + sides[(k + 2) % 4]
        vertical = sides[(k + 1) % 4] + sides[(k + 3) % 4]
        scores.append(abs(math.log(horizontal / vertical) - want))
    best = min(scores)
    candidates = [k for k in range(4) if scores[k] <= best + 0.05]
    top = min(candidates, key=lambda k: q[k, 1] + q[(k + 1) % 4, 1])
    return np.roll(q, -top, axis=0)


def _resolves(
    scale: int, corners: np.ndarray, field_mm: tuple[float, float], mm_per_px: float
) -> bool:
    """True when the reduced copy still has a pixel for every rectified pixel."""
    side_px = float(np.linalg.norm(corners[1] - corners[0])) / scale
    return scale == 1 or side_px / field_mm[0] >= 1.0 / mm_per_px


def _rectify(
    image: np.ndarray,
    corners: np.ndarray,
    field_mm: tuple[float, float],
    mm_per_px: float,
    size: tuple[int, int],
) -> np.ndarray:
    w, h = field_mm[0] / mm_per_px, field_mm[1] / mm_per_px
    # Pixel (0, 0) samples the field's first mm_per_px square: its centre is half a pixel in.
    dst = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    m = cv2.getPerspectiveTransform(corners.astype(np.float32), dst.astype(np.float32))
    return cv2.warpPerspective(
        image, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def path_mask(
    rectified: np.ndarray, params: AerialParams, field_px: tuple[int, int]
) -> tuple[np.ndarray, float]:
    """uint8 mask (255 = path) of a rectified grey field image, and the threshold used.

    Grey, Gaussian blur, light flattened, then Otsu's threshold (or the given one).
    Pixels outside the field's `field_px` (width, height) are never path.
    """
    mpp = params.mm_per_px
    grey = rectified
    if params.blur_mm > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), params.blur_mm / mpp)
    if params.flatten_mm > 0:
        grey = _flatten(grey, params.flatten_mm / mpp)
    fw, fh = field_px
    inner = grey[:fh, :fw]
    if params.threshold is None:
        threshold, _ = cv2.threshold(inner, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    else:
        threshold = float(params.threshold)
    _, white = cv2.threshold(grey, threshold, 255, cv2.THRESH_BINARY)
    white[fh:, :] = 0
    white[:, fw:] = 0
    return white, float(threshold)


def _flatten(grey: np.ndarray, radius_px: float) -> np.ndarray:
    """Grey divided by the local white level, so uneven light no longer moves the threshold."""
    h, w = grey.shape
    step = max(1, int(radius_px // 12))
    tiny = cv2.resize(grey, (max(1, w // step), max(1, h // step)), interpolation=cv2.INTER_AREA)
    k = 2 * max(1, round(radius_px / step)) + 1
    local = cv2.dilate(tiny, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    local = cv2.GaussianBlur(local, (0, 0), k / 4.0)
    local = cv2.resize(local, (w, h), interpolation=cv2.INTER_LINEAR)
    local = cv2.max(local, 1)
    return cv2.divide(grey, local, scale=220.0)


def _cell_centres_px(shape: tuple[int, int], cell_px: float) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = shape
    xs = ((np.arange(cols) + 0.5) * cell_px - 0.5).astype(np.float32)
    ys = ((np.arange(rows) + 0.5) * cell_px - 0.5).astype(np.float32)
    return np.meshgrid(xs, ys)


def clearance_px(
    white: np.ndarray, band_px: int = 0, field_px: tuple[int, int] | None = None
) -> np.ndarray:
    """float32 distance (pixels, centre to centre) from each pixel to the nearest non-path one.

    Beyond the image counts as not path, except a band `band_px` wide all round the field
    (its first `field_px` (width, height) pixels): the tape, which the robot may overhang.
    """
    pad = 1 + max(0, band_px)
    padded = cv2.copyMakeBorder(white, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    if band_px > 0:
        fw, fh = field_px if field_px is not None else (white.shape[1], white.shape[0])
        inner = padded[pad : pad + fh, pad : pad + fw].copy()
        b = band_px
        padded[pad - b : pad + fh + b, pad - b : pad + fw + b] = 255
        padded[pad : pad + fh, pad : pad + fw] = inner
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist[pad:-pad, pad:-pad]


def centre_may_stand(clearance: np.ndarray, params: AerialParams) -> np.ndarray:
    """bool per rectified pixel: the robot's disc plus clearance fits wherever in the pixel
    its centre stands.

    The inflated-obstacle layer at the image's own resolution (what `navigable_cells`
    samples at cell centres), kept in the map so that straight legs can be checked
    finer than the cells: a segment touching only such pixels keeps the footprint on path.
    """
    # A pixel's distance is centre to centre; the edge of path lies half a pixel nearer, and
    # a point of the pixel up to half its diagonal away from its centre.
    margin_px = 0.5 + math.sqrt(0.5)
    need_mm = params.robot_mm / 2.0 + params.clearance_mm
    return (clearance - margin_px) * params.mm_per_px >= need_mm


def navigable_cells(
    white: np.ndarray,
    params: AerialParams,
    shape: tuple[int, int],
    clearance: np.ndarray | None = None,
) -> np.ndarray:
    """(rows, cols) bool: enough path in the cell and the robot's disc fits on path around it.

    The footprint is checked once for the whole image with a distance transform
    (inflation as in a costmap, `clearance_px`, passed in when already computed), then
    sampled at the cell centres.
    """
    rows, cols = shape
    mpp = params.mm_per_px
    dist = clearance_px(white) if clearance is None else clearance
    mx, my = _cell_centres_px(shape, params.cell_mm / mpp)
    at_centre = cv2.remap(dist, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    # A pixel's distance is centre to centre; the edge of path lies half a pixel nearer.
    fits = (at_centre - 0.5) * mpp >= params.robot_mm / 2.0 + params.clearance_mm
    fraction = cv2.resize(
        (white > 0).astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA
    )
    return fits & (fraction >= params.min_white - 1e-6) & (at_centre > 0)


def find_subfields(
    white: np.ndarray, navigable: np.ndarray, params: AerialParams, field_px: tuple[int, int]
) -> tuple[np.ndarray, tuple[Subfield, ...]]:
    """Per-cell soil labels and the subfields: connected soil regions bigger than a footprint.

    A cell belongs to the subfield that covers more than half of it.
    """
    rows, cols = navigable.shape
    mpp = params.mm_per_px
    fw, fh = field_px
    soil_px = np.zeros_like(white)
    soil_px[:fh, :fw] = cv2.bitwise_not(white[:fh, :fw])
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(soil_px, connectivity=8)
    min_area_mm2 = max(math.pi * (params.robot_mm / 2.0) ** 2, params.cell_mm**2)
    keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] * mpp * mpp >= min_area_mm2]
    # Centroids in cell units: cell (r, c) has its centre at (r, c).
    cent = {
        k: (
            (centroids[k, 1] + 0.5) * mpp / params.cell_mm - 0.5,
            (centroids[k, 0] + 0.5) * mpp / params.cell_mm - 0.5,
        )
        for k in keep
    }
    ordered = _reading_order(keep, cent, max(1.0, params.robot_mm / params.cell_mm))

    soil = np.zeros((rows, cols), np.int16)
    best = np.zeros((rows, cols), np.float32)
    for new, k in enumerate(ordered, start=1):
        frac = cv2.resize(
            (labels == k).astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA
        )
        take = (frac > 0.5) & (frac > best)
        soil[take] = new
        best = np.maximum(best, frac)

    cell_px = params.cell_mm / mpp
    mx, my = _cell_centres_px((rows, cols), cell_px)
    nav_r, nav_c = np.nonzero(navigable)
    px, py = mx[nav_r, nav_c], my[nav_r, nav_c]
    margin = math.ceil(params.robot_mm / mpp + 0.5 + cell_px) + 1
    subfields = []
    for new, k in enumerate(ordered, start=1):
        # Viewpoints: navigable cell centres within one robot diameter of this soil,
        # measured on a distance transform of the region's neighbourhood only.
        x, y, bw, bh = (int(v) for v in stats[k, :4])
        x0, y0 = max(0, x - margin), max(0, y - margin)
        x1, y1 = min(white.shape[1], x + bw + margin), min(white.shape[0], y + bh + margin)
        sel = (px >= x0) & (px <= x1 - 1) & (py >= y0) & (py <= y1 - 1)
        views: tuple[Cell, ...] = ()
        if np.any(sel):
            crop = (labels[y0:y1, x0:x1] != k).astype(np.uint8)
            dist = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            d = cv2.remap(
                dist,
                (px[sel] - x0).reshape(1, -1).astype(np.float32),
                (py[sel] - y0).reshape(1, -1).astype(np.float32),
                cv2.INTER_LINEAR,
            ).ravel()
            near = d - 0.5 <= params.robot_mm / mpp
            views = tuple(
                (int(r), int(c)) for r, c in zip(nav_r[sel][near], nav_c[sel][near], strict=True)
            )
        subfields.append(
            Subfield(
                id=f"S{new}",
                cells=np.argwhere(soil == new).astype(np.int64),
                centroid=(float(cent[k][0]), float(cent[k][1])),
                viewpoints=views,
            )
        )
    return soil, tuple(subfields)


def _reading_order(
    keys: list[int], centroid: dict[int, tuple[float, float]], line_cells: float
) -> list[int]:
    """Top to bottom in lines (within `line_cells` rows of a line's first), left to right."""
    by_row = sorted(keys, key=lambda k: centroid[k])
    lines: list[list[int]] = []
    for k in by_row:
        if lines and centroid[k][0] - centroid[lines[-1][0]][0] <= line_cells:
            lines[-1].append(k)
        else:
            lines.append([k])
    return [k for line in lines for k in sorted(line, key=lambda k: centroid[k][1])]


# Tape profiles: this far out from the field's edge, in steps of this, per side this many.
_TAPE_SEARCH_MM = 200.0
_TAPE_STEP_MM = 1.0
_TAPE_PROFILES = 64


def measure_tape_mm(
    value: np.ndarray, corners: np.ndarray, field_mm: tuple[float, float]
) -> float | None:
    """The width of the dark tape outside the field's edge, in field mm (None: not seen).

    `value` is the photo's brightest channel and `corners` the field's inner corners in
    its pixels (top-left first, clockwise). Along each side, brightness profiles run out
    from the inner edge through the tape onto the ground beyond; the tape's outer edge is
    where a profile crosses halfway between the tape and the ground, as the inner edge
    was found. Each side's width is the median over its profiles (clutter against the
    tape widens a few), and the narrowest side's is the tape's.
    """
    w, h = field_mm
    rect = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    to_px = cv2.getPerspectiveTransform(rect, np.asarray(corners, np.float32))
    s = np.arange(0.0, _TAPE_SEARCH_MM + 1e-9, _TAPE_STEP_MM)
    u = np.linspace(0.1, 0.9, _TAPE_PROFILES)
    sides = (
        (np.stack([u * w, 0 * u], 1), (0.0, -1.0)),
        (np.stack([0 * u + w, u * h], 1), (1.0, 0.0)),
        (np.stack([u * w, 0 * u + h], 1), (0.0, 1.0)),
        (np.stack([0 * u, u * h], 1), (-1.0, 0.0)),
    )
    img = value.astype(np.float32)
    widths = []
    for base, out in sides:
        pts = base[:, None, :] + s[None, :, None] * np.array(out)[None, None, :]
        px = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), to_px).reshape(len(u), len(s), 2)
        prof = cv2.remap(
            img,
            px[..., 0].astype(np.float32),
            px[..., 1].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=-1.0,
        )
        side = _tape_widths(prof)
        if len(side) >= _TAPE_PROFILES // 4:
            widths.append(float(np.median(side)))
    return min(widths) if widths else None


def _tape_widths(prof: np.ndarray) -> np.ndarray:
    """Where each profile (tape first, from the field's edge at 0) turns bright again, mm."""
    lo = np.percentile(prof, 10, axis=1)
    hi = np.percentile(prof, 90, axis=1)
    mid = (lo + hi) / 2.0
    below = prof < mid[:, None]
    seen = np.maximum.accumulate(below, axis=1)
    crossing = seen & ~below
    j = np.argmax(crossing, axis=1)
    start = np.argmax(below, axis=1)
    ok = (
        crossing.any(axis=1)
        & (hi - lo >= _MIN_CONTRAST)
        & (start * _TAPE_STEP_MM <= 10.0)
        & (prof.min(axis=1) >= 0.0)
        & (j > 0)
    )
    rows = np.flatnonzero(ok)
    j = j[rows]
    v0, v1 = prof[rows, j - 1], prof[rows, j]
    frac = (mid[rows] - v0) / np.maximum(v1 - v0, 1e-6)
    return (j - 1 + np.clip(frac, 0.0, 1.0)) * _TAPE_STEP_MM


def _find_robot_pose(image: np.ndarray, corners: np.ndarray, params: AerialParams) -> Pose | None:
    mpp = params.marker_mm_per_px
    w_mm, h_mm = params.field_mm
    size = (max(1, round(w_mm / mpp)), max(1, round(h_mm / mpp)))
    rect = _grey(_rectify(image, corners, params.field_mm, mpp, size))
    pose = find_robot(rect, mpp, params.marker_id)
    if pose is None or not (0 <= pose.x_mm < w_mm and 0 <= pose.y_mm < h_mm):
        return None
    return pose


def _dock(navigable: np.ndarray, params: AerialParams) -> Cell | None:
    """The configured dock's cell, else the navigable cell nearest the bottom edge's middle."""
    rows, cols = navigable.shape
    if params.dock_mm is not None:
        x, y = params.dock_mm
        cell = (math.floor(y / params.cell_mm), math.floor(x / params.cell_mm))
        if not (0 <= cell[0] < rows and 0 <= cell[1] < cols):
            raise InputError(f"dock at ({x:g}, {y:g}) mm is outside the field")
        return cell
    free = np.argwhere(navigable)
    if len(free) == 0:
        return None
    centres = (free + 0.5) * params.cell_mm
    target = np.array([params.field_mm[1], params.field_mm[0] / 2.0])
    d2 = np.sum((centres - target) ** 2, axis=1)
    # Ties (symmetric fields) go to the lowest, then leftmost cell: argmin is first-wins.
    order = np.lexsort((free[:, 1], -free[:, 0], np.round(d2, 6)))
    r, c = free[order[0]]
    return (int(r), int(c))
