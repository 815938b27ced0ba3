"""The simulated study field: moisture that varies, dries and gets rain, with every device twinned.

`SimWorld` is the paper's field as the paper lays it out (2000 x 1600 mm inside black tape
50 mm wide, a rhombus path 250 mm wide joining the edge midpoints, five subfields of soil
with one sensor each, the dock on the path). At each vertex the path meets the tape; the
map lets the robot round it by overhanging the tape (`AerialParams.edge_overhang_mm`). Its
moisture is a level per subfield that dries over time, plus a smooth spatial pattern and local
patches, so one sensor can read dry where most of its subfield is not; with
`patches_per_subfield` the soil has dry spots of its own, clear of the sensors, that dry ahead
of their subfield, and `truth_per_cell` gives the truth per map cell (for tests). Every device
speaks its real protocol: the XBee coordinator twin and the Firebird V twin sit on
pseudo-terminals and the project's own drivers open them; the cameras render what the robot
and the camera above the field would see. One `ScaledClock` runs the world (and should run
the engine) `speed` times faster than real time.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from core.aerial import build_field_map
from core.clock import Clock, ScaledClock
from core.config import Config
from core.grid import FieldMap, Pose
from core.sensors import SensorSpec
from hardware.camera import FunctionCamera
from hardware.sim.aerial_image import AerialTruth, paper_scene, render_aerial
from hardware.sim.firebird_twin import FirebirdTwin
from hardware.sim.soil_image import render_soil
from hardware.sim.xbee_twin import SimRouter, XBeeCoordinatorTwin

# The moisture field is kept as rasters at this resolution (the field is 200 x 160 of them).
RASTER_MM = 10.0
_PATH_GRAY = 200  # what the robot's camera sees when it looks at the path, not soil


@dataclass(frozen=True)
class Patch:
    """A local wet (+) or dry (-) spot: `delta_pct` at the centre, Gaussian of `radius_mm`."""

    x_mm: float
    y_mm: float
    radius_mm: float
    delta_pct: float


@dataclass(frozen=True)
class _NaturalPatch:
    """A dry spot of the soil itself (sand, a blocked dripper): it dries `dry_pct_per_h`
    faster than its subfield since `since_s`, down to `max_depth_pct`; water evens it again."""

    patch: Patch
    subfield: str
    since_s: float
    dry_pct_per_h: float
    max_depth_pct: float

    def delta_at(self, t: float) -> float:
        extra = self.dry_pct_per_h * max(0.0, t - self.since_s) / 3600.0
        return max(-self.max_depth_pct, self.patch.delta_pct - extra)


@dataclass
class _Level:
    """One subfield's moisture level: `vwc_pct` at `since_s`, drying at `dry_pct_per_h`."""

    vwc_pct: float
    since_s: float
    dry_pct_per_h: float

    def at(self, t: float, floor: float) -> float:
        dried = self.dry_pct_per_h * max(0.0, t - self.since_s) / 3600.0
        return max(min(floor, self.vwc_pct), self.vwc_pct - dried)


def volts_for_vwc(vwc_pct: float, spec: SensorSpec) -> float:
    """The sensor's output volts at `vwc_pct`: `core.sensors.vwc_from_volts` inverted."""
    if spec.table:
        pts = sorted(spec.table, key=lambda p: p[1])
        vs = np.array([p[0] for p in pts], float)
        pcts = np.array([p[1] for p in pts], float)
        return float(np.interp(vwc_pct, pcts, vs))
    return spec.dry_v + vwc_pct / spec.wet_pct * (spec.wet_v - spec.dry_v)


def pin_volts_for_vwc(vwc_pct: float, spec: SensorSpec) -> float:
    """Volts at the XBee pin: the sensor's volts through the resistor divider."""
    return max(0.0, min(spec.vref_v, volts_for_vwc(vwc_pct, spec) / spec.divider))


class SimWorld:
    """The simulated field with its twins; `start()` plugs them in, `stop()` pulls them out.

    Ports: `xbee_port` (the coordinator, in the mode `config.network.mode` names unless
    `api_mode` says otherwise: 1, 2 or 0 for text) and
    `robot_port` (the Firebird V, the protocol `config.robot.spec` names). Cameras:
    `robot_camera` and `aerial_camera` (`hardware.camera.FunctionCamera`). The field map is
    built from the aerial camera's first photo by the real pipeline, with each subfield's
    sensor cell added.
    """

    def __init__(
        self,
        speed: float = 1.0,
        seed: int = 0,
        *,
        config: Config | None = None,
        clock: Clock | None = None,
        sample_interval_s: float = 10.0,
        initial_vwc_pct: float = 32.0,
        dry_pct_per_h: float = 0.4,
        variation_pct: float = 3.0,
        sensor_noise_pct: float = 0.2,
        floor_pct: float = 3.0,
        api_mode: int | None = None,
        camera_size: tuple[int, int] = (320, 240),
        aerial_size: tuple[int, int] = (960, 720),
        battery_v: float = 12.0,
        slip: float = 0.0,
        patches_per_subfield: int = 0,
        patch_depth_pct: float = 8.0,
        patch_dry_pct_per_h: float = 0.0,
    ) -> None:
        self.config = config or Config.simulated()
        self.clock: Clock = clock or ScaledClock(speed)
        """The world's time; give the engine the same clock."""
        self.speed = float(getattr(self.clock, "speed", speed))
        """How many times faster than real time the twins run."""
        self.seed = seed
        self.sample_interval_s = sample_interval_s
        self.sensor_noise_pct = sensor_noise_pct
        self.floor_pct = floor_pct
        self.camera_size = camera_size
        self.aerial_size = aerial_size
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._frames = 0
        params = self.config.field.params
        dock = params.dock_mm or (params.field_mm[0] / 2, params.field_mm[1] - 150.0)
        self.dock_pose = Pose(float(dock[0]), float(dock[1]), float(params.dock_heading_deg))
        self._scene = paper_scene(
            field_mm=params.field_mm, image_size=aerial_size, seed=seed, vertex_inset_mm=0.0
        )
        photo, truth = render_aerial(dataclasses.replace(self._scene, robot=self.dock_pose))
        self.truth: AerialTruth = truth
        """Where the path, the soil and the robot really are."""
        self._labels = truth.soil_labels(RASTER_MM)
        fmap = build_field_map(photo, params)
        # Map ids come from the map's reading order; the world's own labels are matched to
        # them through each subfield's centroid, so the two can never disagree silently.
        self._label_of: dict[str, int] = {}
        for sub in fmap.subfields:
            x, y = fmap.cell_center_mm((round(sub.centroid[0]), round(sub.centroid[1])))
            self._label_of[sub.id] = self._label_at(x, y)
        if sorted(self._label_of.values()) != list(range(1, len(truth.subfield_ids) + 1)):
            found = {sid: label for sid, label in self._label_of.items()}
            raise RuntimeError(f"the aerial pipeline did not find the field's subfields: {found}")
        self.sensor_mm: dict[str, tuple[float, float]] = {}
        """Where each subfield's sensor is buried (field mm): its region's centroid."""
        for sid, label in self._label_of.items():
            ys, xs = np.nonzero(self._labels == label)
            self.sensor_mm[sid] = (
                float((xs.mean() + 0.5) * RASTER_MM),
                float((ys.mean() + 0.5) * RASTER_MM),
            )
        self.field_map: FieldMap = dataclasses.replace(
            fmap,
            sensors={sid: fmap.cell_at_mm(*xy) for sid, xy in self.sensor_mm.items()},
        )
        """The map the real aerial pipeline builds from this world, with the sensor cells."""
        self._pattern = self._smooth_pattern(variation_pct)
        now = self.clock.now()
        self._levels = {
            sid: _Level(float(initial_vwc_pct), now, float(dry_pct_per_h)) for sid in self._label_of
        }
        self._patches: list[Patch] = []
        self._natural = self._natural_patches(
            patches_per_subfield, patch_depth_pct, patch_dry_pct_per_h, now
        )
        self._failed: set[str] = set()
        self._obstacles: list[tuple[float, float, float]] = []
        specs = {s.subfield: s for s in self.config.sensors}
        self._spec_of_node: dict[str, SensorSpec] = {}
        routers = []
        for k, sid in enumerate(sorted(self._label_of)):
            spec = specs.get(sid)
            if spec is None:
                continue
            addr = spec.node.upper() if _is_addr64(spec.node) else f"0013A2004200{k:04X}"
            # Its identifier is the spec's node, so text-mode lines name it as configured.
            name = spec.node
            routers.append(
                SimRouter(addr64=addr, addr16=0x1000 + k, node_id=name, channels=(spec.channel,))
            )
            self._spec_of_node[name] = spec
        if api_mode is None:
            # The coordinator is set up the way the configuration says it is.
            api_mode = {"api1": 1, "api2": 2, "text": 0}[self.config.network.mode]
        self.xbee = XBeeCoordinatorTwin(
            routers,
            api_mode=api_mode,
            interval_s=sample_interval_s,
            source=self._pin_volts,
            time_fn=self.clock.now,
        )
        """The coordinator twin; its routers sample the field at their sensors."""
        spec = self.config.robot.spec
        self.firebird = FirebirdTwin(
            spec.protocol,
            spec=spec,
            start_pose=self.dock_pose,
            speed_scale=self.speed,
            slip=slip,
            battery_v=battery_v,
            seed=seed,
            blocked=self.blocked,
        )
        """The robot twin: blocked where the field map says soil."""
        self.robot_camera = FunctionCamera(self.render_robot_view, "simulated robot camera")
        self.aerial_camera = FunctionCamera(self.render_aerial_view, "simulated aerial camera")
        self._started = False
        self._stopped = False

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> SimWorld:
        if self._stopped:
            raise RuntimeError("a stopped SimWorld cannot be started again")
        if not self._started:
            self._started = True
            self.xbee.start()
            self.firebird.start()
        return self

    def stop(self) -> None:
        """Unplug the twins (the robot twin holds a pty from the start: always released)."""
        if self._stopped:
            return
        self._stopped = True
        self._started = False
        self.xbee.stop()
        self.firebird.stop()

    def __enter__(self) -> SimWorld:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def xbee_port(self) -> str:
        return self.xbee.port

    @property
    def robot_port(self) -> str:
        return self.firebird.port

    @property
    def subfields(self) -> tuple[str, ...]:
        return tuple(self._label_of)

    # -- moisture --------------------------------------------------------------------------

    def _smooth_pattern(self, amplitude_pct: float) -> np.ndarray:
        """Zero-mean smooth variation inside each subfield, std `amplitude_pct`."""
        noise = self._rng.standard_normal(self._labels.shape).astype(np.float32)
        # ~250 mm correlation length: one subfield holds a few wetter and drier areas.
        field = cv2.GaussianBlur(noise, (0, 0), 250.0 / RASTER_MM)
        out = np.zeros_like(field)
        for label in self._label_of.values():
            inside = self._labels == label
            vals = field[inside]
            out[inside] = (vals - vals.mean()) / max(float(vals.std()), 1e-9) * amplitude_pct
        return out

    def _label_at(self, x_mm: float, y_mm: float) -> int:
        r, c = int(y_mm // RASTER_MM), int(x_mm // RASTER_MM)
        if not (0 <= r < self._labels.shape[0] and 0 <= c < self._labels.shape[1]):
            return 0
        return int(self._labels[r, c])

    def moisture_at(self, x_mm: float, y_mm: float, t: float | None = None) -> float | None:
        """True VWC % of the soil at a field point (None on the path or outside the field)."""
        label = self._label_at(x_mm, y_mm)
        sid = next((s for s, k in self._label_of.items() if k == label), None)
        if sid is None:
            return None
        t = self.clock.now() if t is None else t
        r, c = int(y_mm // RASTER_MM), int(x_mm // RASTER_MM)
        with self._lock:
            v = self._levels[sid].at(t, self.floor_pct) + float(self._pattern[r, c])
            for p in self._patches_at(t):
                d2 = (x_mm - p.x_mm) ** 2 + (y_mm - p.y_mm) ** 2
                v += p.delta_pct * math.exp(-d2 / (2 * p.radius_mm**2))
        return float(min(100.0, max(0.0, v)))

    def moisture_raster(self, t: float | None = None) -> np.ndarray:
        """True VWC % over the field at `RASTER_MM` per pixel (NaN where there is no soil)."""
        t = self.clock.now() if t is None else t
        out = np.full(self._labels.shape, np.nan, np.float32)
        with self._lock:
            for sid, label in self._label_of.items():
                inside = self._labels == label
                out[inside] = self._levels[sid].at(t, self.floor_pct) + self._pattern[inside]
            patches = self._patches_at(t)
            if patches:
                ys, xs = np.mgrid[0 : out.shape[0], 0 : out.shape[1]]
                xs = (xs + 0.5) * RASTER_MM
                ys = (ys + 0.5) * RASTER_MM
                for p in patches:
                    d2 = (xs - p.x_mm) ** 2 + (ys - p.y_mm) ** 2
                    out += (p.delta_pct * np.exp(-d2 / (2 * p.radius_mm**2))).astype(np.float32)
        return np.clip(out, 0.0, 100.0)

    def truth_per_cell(self, fmap: FieldMap, t: float | None = None) -> np.ndarray:
        """True VWC % per cell of `fmap` (for tests): the mean of the raster's soil pixels
        whose centres fall in the cell, NaN where the map has no soil or the truth none."""
        raster = self.moisture_raster(t).astype(np.float64)
        rows, cols = fmap.shape
        ri = np.minimum(((np.arange(raster.shape[0]) + 0.5) * RASTER_MM // fmap.cell_mm), rows - 1)
        ci = np.minimum(((np.arange(raster.shape[1]) + 0.5) * RASTER_MM // fmap.cell_mm), cols - 1)
        cell = (ri.astype(int)[:, None] * cols + ci.astype(int)[None, :]).ravel()
        ok = np.isfinite(raster).ravel()
        sums = np.bincount(cell[ok], raster.ravel()[ok], rows * cols)
        counts = np.bincount(cell[ok], minlength=rows * cols)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = (sums / counts).reshape(rows, cols)
        soil = np.zeros((rows, cols), bool) if fmap.soil is None else fmap.soil > 0
        return np.where(soil & (counts.reshape(rows, cols) > 0), out, np.nan)

    def subfield_mean(self, subfield: str, t: float | None = None) -> float:
        """Mean true VWC % over the subfield's soil."""
        raster = self.moisture_raster(t)
        return float(np.nanmean(raster[self._labels == self._label_of[subfield]]))

    def level(self, subfield: str) -> float:
        """The subfield's level now (its mean before patches)."""
        with self._lock:
            return self._levels[subfield].at(self.clock.now(), self.floor_pct)

    def sensor_vwc(self, subfield: str, t: float | None = None) -> float:
        """True VWC % at the subfield's sensor (what it reads, before its noise)."""
        v = self.moisture_at(*self.sensor_mm[subfield], t=t)
        assert v is not None  # sensors are buried in soil by construction
        return v

    def _set(self, subfield: str, vwc_pct: float, dry_pct_per_h: float | None = None) -> None:
        if subfield not in self._levels:
            raise KeyError(f"unknown subfield {subfield}")
        now = self.clock.now()
        with self._lock:
            old = self._levels[subfield]
            rate = old.dry_pct_per_h if dry_pct_per_h is None else float(dry_pct_per_h)
            self._levels[subfield] = _Level(float(min(100.0, max(0.0, vwc_pct))), now, rate)

    def set_moisture(self, subfield: str, vwc_pct: float) -> None:
        """Set a subfield's level (its mean VWC before patches) as of now."""
        self._set(subfield, vwc_pct)

    def set_drying(self, dry_pct_per_h: float, subfield: str | None = None) -> None:
        """How fast a subfield (default: every one) loses moisture, VWC points per hour."""
        for sid in [subfield] if subfield else list(self._levels):
            self._set(sid, self.level(sid), dry_pct_per_h)

    def irrigate(self, subfield: str, amount_pct: float) -> None:
        """Water one subfield: its level rises by `amount_pct` and its dry spots even out
        to their first depth (they start drying ahead of the soil around them again)."""
        self._set(subfield, self.level(subfield) + amount_pct)
        now = self.clock.now()
        with self._lock:
            self._natural = [
                dataclasses.replace(n, since_s=now) if n.subfield == subfield else n
                for n in self._natural
            ]

    def rain(self, amount_pct: float) -> None:
        """Rain on the whole field: every level rises by `amount_pct`."""
        for sid in list(self._levels):
            self.irrigate(sid, amount_pct)

    @property
    def natural_patches(self) -> tuple[Patch, ...]:
        """The soil's own dry spots as they are now (not those added by `add_patch`)."""
        now = self.clock.now()
        with self._lock:
            return tuple(
                dataclasses.replace(n.patch, delta_pct=n.delta_at(now)) for n in self._natural
            )

    def _patches_at(self, t: float) -> list[Patch]:
        """Every patch at time `t` (call with the lock held)."""
        natural = [dataclasses.replace(n.patch, delta_pct=n.delta_at(t)) for n in self._natural]
        return self._patches + natural

    def _natural_patches(
        self, per_subfield: int, depth_pct: float, dry_pct_per_h: float, now: float
    ) -> list[_NaturalPatch]:
        """Dry spots drawn inside each subfield, clear of its sensor, so it cannot see them."""
        if per_subfield <= 0:
            return []
        # Their own generator: the pattern and the sensors' noise stay as without patches.
        rng = np.random.default_rng([self.seed, 12])
        out = []
        for sid, label in self._label_of.items():
            ys, xs = np.nonzero(self._labels == label)
            sx, sy = self.sensor_mm[sid]
            placed = 0
            for _ in range(200 * per_subfield):
                if placed == per_subfield:
                    break
                i = int(rng.integers(len(xs)))
                x, y = (xs[i] + 0.5) * RASTER_MM, (ys[i] + 0.5) * RASTER_MM
                radius = float(rng.uniform(60.0, 120.0))
                if math.hypot(x - sx, y - sy) < 3.0 * radius:
                    continue  # felt at the sensor by < 1.2 % of its depth: a spot it misses
                depth = float(rng.uniform(0.5, 1.0)) * depth_pct
                patch = Patch(float(x), float(y), radius, -depth)
                out.append(_NaturalPatch(patch, sid, now, dry_pct_per_h, 2.5 * depth_pct))
                placed += 1
        return out

    def add_patch(self, patch: Patch) -> None:
        with self._lock:
            self._patches.append(patch)

    def clear_patches(self) -> None:
        with self._lock:
            self._patches.clear()

    def dry_spot_at_sensor(
        self, subfield: str, delta_pct: float = -20.0, radius_mm: float = 60.0
    ) -> Patch:
        """A dry spot right where the sensor is: it reads dry while its subfield is not."""
        x, y = self.sensor_mm[subfield]
        patch = Patch(x, y, radius_mm, delta_pct)
        self.add_patch(patch)
        return patch

    def fail_sensor(self, subfield: str, failed: bool = True) -> None:
        """An unplugged sensor: its pin reads 0 V (the engine must call it a fault)."""
        with self._lock:
            (self._failed.add if failed else self._failed.discard)(subfield)

    def _pin_volts(self, node: str, channel: str, t: float) -> float:
        spec = self._spec_of_node.get(node)
        if spec is None:
            return 0.0
        with self._lock:
            failed = spec.subfield in self._failed
            noise = float(self._rng.normal(0.0, self.sensor_noise_pct))
        if failed:
            return 0.0
        return pin_volts_for_vwc(self.sensor_vwc(spec.subfield, t) + noise, spec)

    # -- robot and cameras -----------------------------------------------------------------

    def add_obstacle(self, x_mm: float, y_mm: float, radius_mm: float) -> None:
        """Something lying on the path that the robot's centre cannot get within `radius_mm` of."""
        with self._lock:
            self._obstacles.append((x_mm, y_mm, radius_mm))

    def blocked(self, x_mm: float, y_mm: float) -> bool:
        """True where the robot's centre cannot go: soil on the field map, outside, obstacles."""
        fmap = self.field_map
        r, c = fmap.cell_at_mm(x_mm, y_mm)
        if not fmap.in_bounds((r, c)):
            return True
        if fmap.soil is not None and fmap.soil[r, c] > 0:
            return True
        return any((x_mm - ox) ** 2 + (y_mm - oy) ** 2 < rr**2 for ox, oy, rr in self._obstacles)

    def view_point(self, pose: Pose | None = None) -> tuple[float, float] | None:
        """The soil point the robot's camera looks at from `pose` (default: its true pose).

        The camera looks ahead and down; it sees the first soil within 100..400 mm ahead.
        """
        pose = pose or self.firebird.true_pose
        h = math.radians(pose.heading_deg)
        for d in np.arange(100.0, 401.0, 20.0).tolist():
            x = pose.x_mm + d * math.cos(h)
            y = pose.y_mm - d * math.sin(h)
            if self._label_at(x, y) > 0:
                # Centre of the view: a little beyond the soil's edge, if that is soil too.
                x2, y2 = x + 40.0 * math.cos(h), y - 40.0 * math.sin(h)
                return (x2, y2) if self._label_at(x2, y2) > 0 else (x, y)
        return None

    def view_vwc(self, pose: Pose | None = None) -> float | None:
        """Mean true VWC % of the patch of soil the robot's camera sees (None: no soil)."""
        point = self.view_point(pose)
        if point is None:
            return None
        raster = self.moisture_raster()
        r, c = int(point[1] // RASTER_MM), int(point[0] // RASTER_MM)
        k = 6  # +-60 mm: what a frame covers
        win = raster[max(0, r - k) : r + k + 1, max(0, c - k) : c + k + 1]
        if not np.isfinite(win).any():
            return None
        return float(np.nanmean(win))

    def render_robot_view(self) -> np.ndarray:
        """The robot camera's frame: the soil in front of it at its local moisture."""
        vwc = self.view_vwc()
        with self._lock:
            self._frames += 1
            seed = self.seed * 100_003 + self._frames
        if vwc is None:
            w, h = self.camera_size
            return np.full((h, w, 3), _PATH_GRAY, np.uint8)
        return render_soil(vwc, size=self.camera_size, seed=seed).frame

    def render_aerial_view(self) -> np.ndarray:
        """The aerial camera's photo: the field with the robot's marker at its true pose."""
        with self._lock:
            self._frames += 1
            seed = self.seed + self._frames
        scene = dataclasses.replace(self._scene, robot=self.firebird.true_pose, seed=seed)
        return render_aerial(scene)[0]


def _is_addr64(node: str) -> bool:
    return len(node) == 16 and all(ch in "0123456789abcdefABCDEF" for ch in node)
