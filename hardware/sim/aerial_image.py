"""Synthetic aerial photos of a taped field, seen by a tilted camera, with their ground truth.

The world is the ground plane in field millimetres: x to the right, y down the
field, origin at the inner top-left corner of the tape. It is drawn top-down on a
canvas, then projected into a pinhole camera by the plane's homography, lit
unevenly, blurred, made noisy and JPEG-compressed.

The default scene is the paper's study field as the paper lays it out: 2000 x 1600 mm
inside black tape 50 mm wide, a rhombus path 250 mm wide whose centre line joins the
edge midpoints, five subfields of soil. At each vertex the path meets the tape, so the
corner subfields are split from each other; a robot gets round the loop only by
overhanging the field's edge onto the tape (`AerialParams.edge_overhang_mm`).
`vertex_inset_mm` turns the centre line that far inside each midpoint instead, and
`narrowings` close the path in to a chosen width at chosen places (soil discs on both
sides), with the narrowest point and its width as ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from core.grid import Pose

_BGR = tuple[int, int, int]


@dataclass(frozen=True)
class AerialScene:
    """Everything that decides one synthetic aerial photo."""

    field_mm: tuple[float, float] = (2000.0, 1600.0)
    """(width, height) of the field inside the tape."""
    path_mm: float = 250.0
    """Width of the rhombus path."""
    vertex_inset_mm: float = 0.0
    """How far inside each edge midpoint the path's centre line turns (0: on it, the paper's)."""
    narrowings: tuple[tuple[float, float], ...] = ()
    """(fraction round the loop as in `pose_on_path`, width mm): there two soil discs close
    the path in from both sides, leaving exactly `width` between them across the path."""
    tape_mm: float = 50.0
    margin_mm: float = 700.0
    """Ground drawn around the tape; the camera sees replicated ground beyond it."""
    robot: Pose | None = None
    """Where the robot stands (drawn as a dark disc carrying its marker), if anywhere."""
    robot_mm: float = 160.0
    marker_mm: float = 90.0
    """Side of the ArUco marker's black square; a white quiet zone of one bit surrounds it."""
    marker_id: int = 7
    tilt_deg: float = 0.0
    """Camera tilt away from looking straight down."""
    tilt_axis_deg: float = 0.0
    """Direction in the ground plane about which the camera is tilted."""
    rotation_deg: float = 0.0
    """Camera roll about its optical axis: the field appears turned by this much."""
    distance_mm: float = 8000.0
    """Camera distance from the field's centre (paper: 8 m above it)."""
    zoom: float = 0.7
    """Fraction of the image width the field's width would span seen straight down."""
    pan: tuple[float, float] = (0.0, 0.0)
    """Shift of the field in the image, as fractions of the image (width, height)."""
    image_size: tuple[int, int] = (1280, 960)
    """(width, height) in pixels."""
    light_gradient: float = 0.0
    """Light varies linearly across the image by +-this fraction."""
    light_angle_deg: float = 30.0
    noise_sigma: float = 0.0
    """Gaussian sensor noise, grey levels."""
    blur_px: float = 0.7
    """Camera blur (Gaussian sigma) in image pixels."""
    clutter: int = 0
    """Objects of each kind: dark ones touching the tape outside, bright ones outside,
    dark and bright ones on the soil, one dark object touching the tape from inside,
    and a small dark frame on the ground (a decoy region)."""
    jpeg_quality: int | None = None
    world_mm_per_px: float = 2.0
    """Resolution of the top-down canvas the scene is drawn on."""
    seed: int = 0
    soil_bgr: _BGR = (45, 78, 118)
    path_bgr: _BGR = (190, 204, 212)
    tape_bgr: _BGR = (28, 28, 30)
    ground_bgr: _BGR = (75, 125, 95)
    robot_bgr: _BGR = (70, 62, 58)


@dataclass(frozen=True)
class AerialTruth:
    """What a generated photo really shows, in field millimetres and image pixels."""

    corners_px: np.ndarray
    """(4, 2) image points of the field's inner corners, top-left first, clockwise."""
    mm_to_px: np.ndarray
    """3x3 homography from field millimetres to image pixels."""
    field_mm: tuple[float, float]
    path_mm: float
    centre_line_mm: np.ndarray
    """(4, 2) vertices of the path's rhombus centre line: top, right, bottom, left."""
    robot: Pose | None
    robot_mm: float
    subfield_ids: tuple[str, ...] = ("S1", "S2", "S3", "S4", "S5")
    """The subfields in reading order: top-left, top-right, centre, bottom-left, bottom-right."""
    objects_mm: tuple[tuple[float, float, float], ...] = field(default=())
    """(x, y, radius) of clutter lying on the soil inside the field."""
    tape_mm: float = 50.0
    """Width of the tape outside the field's edge."""
    narrowings_mm: tuple[tuple[float, float, float], ...] = field(default=())
    """(x, y, width) of each narrowing: its narrowest point on the centre line, the gap there."""
    narrow_discs_mm: tuple[tuple[float, float, float], ...] = field(default=())
    """(x, y, radius) of the soil discs that make the narrowings."""

    @property
    def px_to_mm(self) -> np.ndarray:
        """3x3 homography from image pixels to field millimetres."""
        return np.linalg.inv(self.mm_to_px)

    def centre_line_distance_mm(self, xy_mm: np.ndarray) -> np.ndarray:
        """Distance of each (x, y) point to the path's centre line."""
        return _polyline_distance(np.asarray(xy_mm, np.float64), self.centre_line_mm)

    def _on_path(self, xy_mm: np.ndarray) -> np.ndarray:
        p = np.asarray(xy_mm, np.float64).reshape(-1, 2)
        w, h = self.field_mm
        inside = (p[:, 0] > 0) & (p[:, 0] < w) & (p[:, 1] > 0) & (p[:, 1] < h)
        on = inside & (self.centre_line_distance_mm(p) < self.path_mm / 2.0)
        return on & (self._disc_distance(p) >= 0.0)

    def _disc_distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance of each point to the nearest narrowing disc (< 0 inside; inf: none)."""
        out = np.full(len(p), np.inf)
        for x, y, r in self.narrow_discs_mm:
            out = np.minimum(out, np.hypot(p[:, 0] - x, p[:, 1] - y) - r)
        return out

    def path_mask(self, mm_per_px: float) -> np.ndarray:
        """bool raster of the true path; pixel (i, j) is centred at ((j, i) + 0.5) * mm_per_px."""
        return self._on_path(self._grid(mm_per_px)).reshape(self._shape(mm_per_px))

    def clearance_mm(
        self, xy_mm: np.ndarray, step_mm: float = 1.0, overhang_mm: float = 0.0
    ) -> np.ndarray:
        """Distance of each (x, y) point to the nearest point that is not path (0 off the path).

        Not path is soil (farther than path_mm / 2 from the centre line, or in a narrowing's
        disc) and what lies beyond the field's edge, or with `overhang_mm` (at most the
        tape's width: the tape is ground) beyond that much past it. The soil's edge is
        sampled every `step_mm` along each segment's offset lines, round ends and the
        narrowings' discs, keeping the samples inside the field that no other part of the
        path covers (1 mm spacing puts the error far below 0.01 mm where it matters).
        """
        p = np.asarray(xy_mm, np.float64).reshape(-1, 2)
        w, h = self.field_mm
        r = self.path_mm / 2.0
        line = self.centre_line_mm
        edge = []
        for a, b in zip(line, np.roll(line, -1, axis=0), strict=True):
            length = float(np.linalg.norm(b - a))
            d = (b - a) / length
            n = np.array([-d[1], d[0]])
            t = np.arange(0.0, length + step_mm, step_mm)[:, None]
            edge += [a + t * d + r * n, a + t * d - r * n]
            phi = np.arange(0.0, 2 * math.pi, step_mm / r)[:, None]
            edge.append(a + r * np.hstack([np.cos(phi), np.sin(phi)]))
        for x, y, rd in self.narrow_discs_mm:
            phi = np.arange(0.0, 2 * math.pi, step_mm / rd)[:, None]
            edge.append(np.array([x, y]) + rd * np.hstack([np.cos(phi), np.sin(phi)]))
        samples = np.vstack(edge)
        in_field = (
            (samples[:, 0] >= -1e-6)
            & (samples[:, 0] <= w + 1e-6)
            & (samples[:, 1] >= -1e-6)
            & (samples[:, 1] <= h + 1e-6)
        )
        disc = self._disc_distance(samples)
        soil = (_polyline_distance(samples, line) > r - 1e-6) | (disc <= 1e-6)
        samples = samples[in_field & soil & (disc >= -1e-6)]
        s2 = (samples**2).sum(axis=1)
        on_path = self._on_path(p)
        clearance = np.zeros(len(p))
        p = p[on_path]
        to_soil = np.empty(len(p))
        for k in range(0, len(p), 512):
            chunk = p[k : k + 512]
            d2 = (chunk**2).sum(axis=1)[:, None] + s2[None, :] - 2.0 * chunk @ samples.T
            to_soil[k : k + 512] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
        to_edge = np.min(np.stack([p[:, 0], w - p[:, 0], p[:, 1], h - p[:, 1]]), axis=0)
        clearance[on_path] = np.minimum(to_soil, to_edge + overhang_mm)
        return clearance

    def soil_labels(self, mm_per_px: float) -> np.ndarray:
        """int raster: 0 path, 1..5 the subfield (reading order) a soil pixel belongs to."""
        p = self._grid(mm_per_px)
        w, h = self.field_mm
        top, right, bottom, left = self.centre_line_mm
        # Inside the centre line's rhombus <=> sum of normalised offsets below one.
        cx, cy = top[0], left[1]
        inside = np.abs(p[:, 0] - cx) / (right[0] - cx) + np.abs(p[:, 1] - cy) / (bottom[1] - cy)
        quadrant = 1 + (p[:, 0] >= w / 2) + 3 * (p[:, 1] >= h / 2)
        labels = np.where(inside < 1.0, 3, quadrant).astype(np.int32)
        labels[self._on_path(p)] = 0
        return labels.reshape(self._shape(mm_per_px))

    def _shape(self, mm_per_px: float) -> tuple[int, int]:
        return (round(self.field_mm[1] / mm_per_px), round(self.field_mm[0] / mm_per_px))

    def _grid(self, mm_per_px: float) -> np.ndarray:
        rows, cols = self._shape(mm_per_px)
        xs = (np.arange(cols) + 0.5) * mm_per_px
        ys = (np.arange(rows) + 0.5) * mm_per_px
        gx, gy = np.meshgrid(xs, ys)
        return np.stack([gx.ravel(), gy.ravel()], axis=1)


def paper_scene(**overrides: object) -> AerialScene:
    """The paper's study field (section V) seen from 8 m, with any fields overridden."""
    return replace(AerialScene(), **overrides)  # type: ignore[arg-type]


def _polyline_distance(p: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    p = p.reshape(-1, 2)
    best = np.full(len(p), np.inf)
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0), strict=True):
        ab = b - a
        t = np.clip(((p - a) @ ab) / float(ab @ ab), 0.0, 1.0)
        d = np.linalg.norm(p - (a + t[:, None] * ab), axis=1)
        best = np.minimum(best, d)
    return best


def centre_line(scene: AerialScene) -> np.ndarray:
    """The rhombus centre line's vertices (top, right, bottom, left) in field mm."""
    w, h = scene.field_mm
    i = scene.vertex_inset_mm
    return np.array([[w / 2, i], [w - i, h / 2], [w / 2, h - i], [i, h / 2]], np.float64)


def pose_on_path(scene: AerialScene, fraction: float) -> Pose:
    """A robot pose on the path's centre line, facing along it.

    `fraction` runs once round the loop from the top vertex, clockwise on screen
    (top -> right -> bottom -> left); the heading points the way it runs.
    """
    line = centre_line(scene)
    seg = np.roll(line, -1, axis=0) - line
    lengths = np.linalg.norm(seg, axis=1)
    along = (fraction % 1.0) * float(lengths.sum())
    k = int(np.searchsorted(np.cumsum(lengths), along, side="right"))
    k = min(k, 3)
    start = along - float(np.sum(lengths[:k]))
    p = line[k] + seg[k] * (start / lengths[k])
    heading = math.degrees(math.atan2(-seg[k][1], seg[k][0]))
    return Pose(float(p[0]), float(p[1]), heading)


# Radius of the soil discs that narrow the path (big: the gap closes in gently on each side).
NARROW_DISC_MM = 150.0


def narrowing_points(scene: AerialScene) -> list[tuple[float, float, float]]:
    """(x, y, width) of each of the scene's narrowings: its narrowest point, the gap there."""
    out = []
    for fraction, width in scene.narrowings:
        pose = pose_on_path(scene, fraction)
        out.append((pose.x_mm, pose.y_mm, float(width)))
    return out


def narrow_discs(scene: AerialScene) -> list[tuple[float, float, float]]:
    """(x, y, radius) of the soil discs that close the path in at each narrowing."""
    out = []
    for fraction, width in scene.narrowings:
        pose = pose_on_path(scene, fraction)
        h = math.radians(pose.heading_deg)
        nx, ny = math.sin(h), math.cos(h)  # across the path (the heading turned right)
        reach = width / 2.0 + NARROW_DISC_MM
        for side in (1.0, -1.0):
            out.append(
                (pose.x_mm + side * reach * nx, pose.y_mm + side * reach * ny, NARROW_DISC_MM)
            )
    return out


def camera_homography(scene: AerialScene) -> np.ndarray:
    """3x3 homography from field millimetres (ground plane) to image pixels."""
    w, h = scene.field_mm
    iw, ih = scene.image_size
    d = scene.distance_mm
    # World: x right, y down the field, z into the ground; the camera looks along +z.
    a = math.radians(scene.tilt_axis_deg)
    axis = np.array([math.cos(a), math.sin(a), 0.0])
    tilt, _ = cv2.Rodrigues(axis * math.radians(scene.tilt_deg))
    roll, _ = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(scene.rotation_deg)]))
    rot = roll @ tilt  # world -> camera
    target = np.array([w / 2, h / 2, 0.0])
    centre = target - d * (rot.T @ np.array([0.0, 0.0, 1.0]))
    t = -rot @ centre
    f = scene.zoom * iw * d / w
    k = np.array(
        [
            [f, 0.0, iw / 2 - 0.5 + scene.pan[0] * iw],
            [0.0, f, ih / 2 - 0.5 + scene.pan[1] * ih],
            [0.0, 0.0, 1.0],
        ]
    )
    hom = k @ np.column_stack([rot[:, 0], rot[:, 1], t])
    return hom / hom[2, 2]


def _project(hom: np.ndarray, xy: np.ndarray) -> np.ndarray:
    pts = np.asarray(xy, np.float64).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(pts, hom).reshape(-1, 2)


class _Canvas:
    """A top-down drawing surface addressed in field millimetres (sub-pixel accurate)."""

    SHIFT = 4

    def __init__(
        self, scene: AerialScene, mm_per_px: float, fill: tuple[float, ...], dtype: type
    ) -> None:
        w, h = scene.field_mm
        self.mpp = mm_per_px
        self.origin = scene.margin_mm + scene.tape_mm
        cols = math.ceil((w + 2 * self.origin) / self.mpp)
        rows = math.ceil((h + 2 * self.origin) / self.mpp)
        self.img = np.empty((rows, cols, len(fill)) if len(fill) > 1 else (rows, cols), dtype)
        # cv2 fills ~20x faster than numpy broadcasting a colour tuple.
        cv2.rectangle(self.img, (0, 0), (cols - 1, rows - 1), fill, -1)
        # OpenCV fills every pixel a shape touches (and its anti-aliasing ignores the
        # sub-pixel shift), so shapes are drawn without it, shrunk by half a pixel.
        self.half = 0.5 * mm_per_px

    def px(self, xy: np.ndarray) -> np.ndarray:
        q = (np.asarray(xy, np.float64) + self.origin) / self.mpp - 0.5
        return np.round(q * (1 << self.SHIFT)).astype(np.int32)

    def poly(self, xy: np.ndarray, colour: tuple[float, ...]) -> None:
        """A convex polygon whose vertices already lie half a pixel inside the true shape."""
        cv2.fillPoly(self.img, [self.px(xy).reshape(-1, 1, 2)], colour, cv2.LINE_8, self.SHIFT)

    def disc(self, xy: tuple[float, float], r_mm: float, colour: tuple[float, ...]) -> None:
        c = self.px(np.array(xy))
        r = round(max(0.0, r_mm - self.half) / self.mpp * (1 << self.SHIFT))
        cv2.circle(self.img, (int(c[0]), int(c[1])), r, colour, -1, cv2.LINE_8, self.SHIFT)

    def rect(self, x0: float, y0: float, x1: float, y1: float, colour: tuple[float, ...]) -> None:
        x0, y0, x1, y1 = x0 + self.half, y0 + self.half, x1 - self.half, y1 - self.half
        self.poly(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), colour)

    def band(self, a: np.ndarray, b: np.ndarray, r_mm: float, colour: tuple[float, ...]) -> None:
        """The points within r_mm of segment a-b, without its round ends."""
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]]) * (r_mm - self.half)
        self.poly(np.array([a + n, b + n, b - n, a - n]), colour)

    def to_field_mm(self) -> np.ndarray:
        """3x3 matrix taking this canvas's pixels to field millimetres."""
        off = 0.5 * self.mpp - self.origin
        return np.array([[self.mpp, 0.0, off], [0.0, self.mpp, off], [0.0, 0.0, 1.0]])

    def seen(self, mm_to_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """The canvas as the camera sees it: warped by `mm_to_px`, ground replicated beyond."""
        return cv2.warpPerspective(
            self.img,
            mm_to_px @ self.to_field_mm(),
            size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )


# Mottling of the ground, soil and path: relative brightness amplitude, grain in mm.
_TEXTURE_MM_PER_PX = 10.0
_TEXTURE_GRAIN_MM = 45.0
_TEXTURE_AMPLITUDE = {"ground": 0.10, "soil": 0.13, "path": 0.02, "tape": 0.03}


def _texture_gain(scene: AerialScene, rng: np.random.Generator, line: np.ndarray) -> _Canvas:
    """A coarse brightness-gain map of the ground (clods, grass patches), multiplied in later."""
    w, h = scene.field_mm
    t = scene.tape_mm
    amp = _Canvas(scene, _TEXTURE_MM_PER_PX, (_TEXTURE_AMPLITUDE["ground"],), np.float32)
    amp.rect(-t, -t, w + t, h + t, (_TEXTURE_AMPLITUDE["tape"],))
    amp.rect(0, 0, w, h, (_TEXTURE_AMPLITUDE["soil"],))
    _draw_path(amp, scene, line, (_TEXTURE_AMPLITUDE["path"],))
    for x, y, r in narrow_discs(scene):
        amp.disc((x, y), r, (_TEXTURE_AMPLITUDE["soil"],))
    rows, cols = amp.img.shape
    step = _TEXTURE_GRAIN_MM / _TEXTURE_MM_PER_PX
    noise = rng.standard_normal((max(2, int(rows / step)), max(2, int(cols / step))))
    noise = cv2.resize(noise.astype(np.float32), (cols, rows), interpolation=cv2.INTER_CUBIC)
    amp.img = 1.0 + amp.img * noise
    return amp


def _draw_path(canvas: _Canvas, scene: AerialScene, line: np.ndarray, colour: tuple) -> None:
    r = scene.path_mm / 2.0
    for a, b in zip(line, np.roll(line, -1, axis=0), strict=True):
        canvas.band(a, b, r, colour)
    for v in line:
        canvas.disc((float(v[0]), float(v[1])), r, colour)


def _draw_marker(canvas: _Canvas, scene: AerialScene, pose: Pose) -> None:
    bit = scene.marker_mm / 6.0
    side_mm = scene.marker_mm + 2 * bit  # black square plus its white quiet zone
    per_bit = 12
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    marker = cv2.aruco.generateImageMarker(dictionary, scene.marker_id, 6 * per_bit, borderBits=1)
    patch = cv2.copyMakeBorder(
        marker, per_bit, per_bit, per_bit, per_bit, cv2.BORDER_CONSTANT, value=255
    )
    patch = cv2.cvtColor(patch, cv2.COLOR_GRAY2BGR)
    n = patch.shape[0]
    h = math.radians(pose.heading_deg)
    fwd = np.array([math.cos(h), -math.sin(h)])
    right = np.array([math.sin(h), math.cos(h)])
    k = side_mm / n / canvas.mpp
    # Patch pixel (u, v) -> canvas pixel: marker up (-v) along the robot's heading.
    centre = (np.array([pose.x_mm, pose.y_mm]) + canvas.origin) / canvas.mpp - 0.5
    lin = np.column_stack([k * right, -k * fwd])
    off = centre - lin @ np.array([(n - 1) / 2.0, (n - 1) / 2.0])
    reach = math.ceil(side_mm / canvas.mpp) + 2
    x0, y0 = int(centre[0]) - reach, int(centre[1]) - reach
    x0c, y0c = max(0, x0), max(0, y0)
    x1c = min(canvas.img.shape[1], int(centre[0]) + reach)
    y1c = min(canvas.img.shape[0], int(centre[1]) + reach)
    if x1c <= x0c or y1c <= y0c:
        return  # off the drawn ground
    roi = canvas.img[y0c:y1c, x0c:x1c]
    m = np.column_stack([lin, off - np.array([x0c, y0c])])
    cv2.warpAffine(
        patch,
        m,
        (roi.shape[1], roi.shape[0]),
        dst=roi,
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_TRANSPARENT,
    )


def _place_on_soil(
    rng: np.random.Generator, scene: AerialScene, line: np.ndarray, r: float, tries: int = 200
) -> tuple[float, float] | None:
    w, h = scene.field_mm
    for _ in range(tries):
        x, y = rng.uniform(r + 30, w - r - 30), rng.uniform(r + 30, h - r - 30)
        d = _polyline_distance(np.array([[x, y]]), line)[0]
        if d > scene.path_mm / 2 + r + 40:
            return float(x), float(y)
    return None


def _draw_clutter(
    canvas: _Canvas, scene: AerialScene, rng: np.random.Generator, line: np.ndarray
) -> list[tuple[float, float, float]]:
    """Draws the clutter; returns the objects lying on the soil inside the field."""
    w, h = scene.field_mm
    t = scene.tape_mm
    dark: _BGR = (22, 20, 24)
    bright: _BGR = (238, 242, 246)
    on_soil: list[tuple[float, float, float]] = []
    for _ in range(scene.clutter):
        # Dark object pressed against the outside of the tape (a hose reel, a crate).
        side = int(rng.integers(4))
        a, b = rng.uniform(150, 350), rng.uniform(80, 250)
        u = rng.uniform(0.15, 0.85)
        if side == 0:
            canvas.rect(u * w - a / 2, -t - b, u * w + a / 2, -t + 5, dark)
        elif side == 1:
            canvas.rect(w + t - 5, u * h - a / 2, w + t + b, u * h + a / 2, dark)
        elif side == 2:
            canvas.rect(u * w - a / 2, h + t - 5, u * w + a / 2, h + t + b, dark)
        else:
            canvas.rect(-t - b, u * h - a / 2, -t + 5, u * h + a / 2, dark)
        # Bright sheet somewhere on the ground outside.
        m = scene.margin_mm
        x = rng.choice(
            [rng.uniform(-t - m + 50, -t - 250), rng.uniform(w + t + 50, w + t + m - 250)]
        )
        y = rng.uniform(-t - m + 50, h + t + m - 250)
        canvas.rect(x, y, x + rng.uniform(120, 200), y + rng.uniform(100, 200), bright)
        # A dark stone and a white plant label on the soil, clear of the path.
        for colour, radius in ((dark, rng.uniform(25, 60)), (bright, rng.uniform(15, 35))):
            spot = _place_on_soil(rng, scene, line, radius)
            if spot is not None:
                canvas.disc(spot, radius, colour)
                on_soil.append((spot[0], spot[1], radius))
    if scene.clutter > 0:
        # A dark bag on the soil in the top-left corner, touching the tape from inside.
        canvas.rect(0.08 * w, -5, 0.08 * w + 140, 90, dark)
        on_soil.append((0.08 * w + 70, 45, 90))
        # A black picture frame on the ground: a smaller tape-bounded region.
        x, y = -t - scene.margin_mm + 60, 0.3 * h
        canvas.rect(x, y, x + 420, y + 320, dark)
        canvas.rect(x + 40, y + 40, x + 380, y + 280, bright)
    return on_soil


def render_aerial(scene: AerialScene) -> tuple[np.ndarray, AerialTruth]:
    """A BGR uint8 aerial photo of the scene and its ground truth (deterministic per seed)."""
    rng = np.random.default_rng(scene.seed)
    w, h = scene.field_mm
    t = scene.tape_mm
    canvas = _Canvas(scene, scene.world_mm_per_px, scene.ground_bgr, np.uint8)
    canvas.rect(-t, -t, w + t, h + t, scene.tape_bgr)
    canvas.rect(0, 0, w, h, scene.soil_bgr)
    line = centre_line(scene)
    _draw_path(canvas, scene, line, scene.path_bgr)
    for x, y, r in narrow_discs(scene):
        canvas.disc((x, y), r, scene.soil_bgr)
    # The path's round ends poke into the tape at the edge midpoints: tape goes over them.
    for x0, y0, x1, y1 in (
        (-t, -t, w + t, 0),
        (-t, h, w + t, h + t),
        (-t, 0, 0, h),
        (w, 0, w + t, h),
    ):
        canvas.rect(x0, y0, x1, y1, scene.tape_bgr)
    on_soil = _draw_clutter(canvas, scene, rng, line)
    if scene.robot is not None:
        canvas.disc((scene.robot.x_mm, scene.robot.y_mm), scene.robot_mm / 2, scene.robot_bgr)
        _draw_marker(canvas, scene, scene.robot)

    mm_to_px = camera_homography(scene)
    # Canvas pixel -> field mm -> image pixel.
    iw, ih = scene.image_size
    gain_canvas = _texture_gain(scene, rng, line)
    gain = gain_canvas.seen(mm_to_px, (iw, ih))
    photo = canvas.seen(mm_to_px, (iw, ih))
    photo = _camera_effects(photo, gain, scene, rng)
    truth = AerialTruth(
        corners_px=_project(mm_to_px, np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)),
        mm_to_px=mm_to_px,
        field_mm=(float(w), float(h)),
        path_mm=float(scene.path_mm),
        centre_line_mm=line,
        robot=scene.robot,
        robot_mm=float(scene.robot_mm),
        objects_mm=tuple(on_soil),
        tape_mm=float(t),
        narrowings_mm=tuple(narrowing_points(scene)),
        narrow_discs_mm=tuple(narrow_discs(scene)),
    )
    return photo, truth


# Standard deviation of the sum of two independent uniform bytes, minus 255.
_TRIANGULAR_SIGMA = math.sqrt(2 * (256**2 - 1) / 12)


def _camera_effects(
    photo: np.ndarray, gain: np.ndarray, scene: AerialScene, rng: np.random.Generator
) -> np.ndarray:
    """Texture and uneven light (one gain), camera blur, sensor noise, JPEG."""
    ih, iw = photo.shape[:2]
    if scene.light_gradient != 0:
        a = math.radians(scene.light_angle_deg)
        xs = np.linspace(-1.0, 1.0, 32, dtype=np.float32)
        ys = np.linspace(-1.0, 1.0, 24, dtype=np.float32) * np.float32(ih / iw)
        gx, gy = np.meshgrid(xs, ys)
        ramp = np.clip(gx * math.cos(a) + gy * math.sin(a), -1.0, 1.0)
        light = (1.0 + scene.light_gradient * ramp).astype(np.float32)
        gain = gain * cv2.resize(light, (iw, ih), interpolation=cv2.INTER_LINEAR)
    # Blur first (8-bit is fastest; the gain varies too slowly for the order to matter),
    # then gain and noise as 8/16-bit saturating OpenCV calls: no float photo at all.
    if scene.blur_px > 0:
        photo = cv2.GaussianBlur(photo, (0, 0), scene.blur_px)
    gain8 = cv2.convertScaleAbs(gain, alpha=128.0)  # gain in 1/128 steps, up to x2
    photo = cv2.multiply(photo, cv2.merge([gain8, gain8, gain8]), scale=1.0 / 128.0)
    if scene.noise_sigma > 0:
        # One sample per pixel for all channels (luminance noise dominates), drawn as the
        # sum of two uniform bytes: triangular, near enough Gaussian, ten times faster.
        u = rng.integers(0, 256, (2, ih, iw), dtype=np.uint8)
        k = scene.noise_sigma / _TRIANGULAR_SIGMA
        noise16 = cv2.addWeighted(u[0], k, u[1], k, -255.0 * k, dtype=cv2.CV_16S)
        photo = cv2.add(photo, cv2.merge([noise16, noise16, noise16]), dtype=cv2.CV_8U)
    if scene.jpeg_quality is not None:
        ok, data = cv2.imencode(".jpg", photo, [cv2.IMWRITE_JPEG_QUALITY, int(scene.jpeg_quality)])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        photo = cv2.imdecode(data, cv2.IMREAD_COLOR)
    return photo
