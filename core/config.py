"""The configuration file: one TOML file read into frozen dataclasses, every mistake named.

Sections reuse the dataclasses the rest of the code already defines (`AerialParams`,
`RobotSpec`, `SensorSpec`, `AlarmPolicy`): their TOML keys are exactly their field names, so
there is one definition of each setting. Relative paths are relative to the config file.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from core.aerial import AerialParams
from core.errors import ConfigError
from core.robot import RobotSpec
from core.sensors import AlarmPolicy, SensorSpec

SIM = "sim"
"""A port or camera source of `"sim"` means the built-in simulated twin of that device."""

NetworkMode = Literal["api1", "api2", "text"]

BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)


@dataclass(frozen=True)
class FieldConfig:
    """[field]: the aerial pipeline's parameters and where the aerial image comes from."""

    params: AerialParams = dataclasses.field(default_factory=AerialParams)
    image: Path | None = None
    """An aerial image file (drone or satellite), when the field is mapped from a file."""
    camera: str | None = None
    """An aerial camera source (device index, /dev/video*, stream URL, or `sim`)."""


@dataclass(frozen=True)
class RobotConfig:
    """[robot]: which serial port the robot is on, and its description."""

    port: str = SIM
    spec: RobotSpec = dataclasses.field(default_factory=RobotSpec)


@dataclass(frozen=True)
class NetworkConfig:
    """[network]: the XBee coordinator attached to this PC."""

    port: str = SIM
    mode: NetworkMode = "api1"
    """`api1` (AP=1), `api2` (AP=2, escaped) or `text` (transparent mode, one line per reading)."""
    baudrate: int = 9600
    report_address: str | None = None
    """64-bit address (16 hex digits) to send each inspection verdict to; None: no report."""


@dataclass(frozen=True)
class MoistureConfig:
    """[moisture]: how soil frames become moisture, and how many are taken."""

    calibration: Path | None = None
    """A calibration profile (TOML from `fieldwatch calibrate`); None: the built-in profile."""
    viewpoints: int = 3
    """Viewpoints per inspection, spread along the subfield's border."""
    quick: bool = False
    """Quick mode: one viewpoint per inspection, whatever `viewpoints` says."""

    @property
    def viewpoints_per_inspection(self) -> int:
        return 1 if self.quick else self.viewpoints


@dataclass(frozen=True)
class DispatchConfig:
    """[dispatch]: when a dry alarm sends the robot."""

    auto: bool = True
    cooldown_s: float = 6 * 3600.0
    """After a false alarm, the subfield is not inspected again for this long..."""
    refall_margin_pct: float = 5.0
    """...unless its sensor falls this many VWC points below the reading that raised it."""


@dataclass(frozen=True)
class CameraConfig:
    """[camera]: the robot's camera."""

    source: str = SIM
    timeout_s: float = 5.0
    retries: int = 2
    """Extra attempts after a failed grab before the viewpoint counts as having no frame."""


@dataclass(frozen=True)
class StorageConfig:
    """[storage]: where history is kept."""

    data_dir: Path | None = None
    """None: `$XDG_DATA_HOME/fieldwatch` (else `~/.local/share/fieldwatch`)."""


@dataclass(frozen=True)
class ServiceConfig:
    """[service]: the headless service's control socket."""

    socket: Path | None = None
    """None: the service's default location."""
    max_clients: int = 64
    """Clients connected at once; the next one is told so and closed."""


def _paper_sensors() -> tuple[SensorSpec, ...]:
    return tuple(
        SensorSpec(subfield=f"S{k}", node=f"0013A20041A7000{k}", channel="AD1") for k in range(1, 6)
    )


@dataclass(frozen=True)
class Config:
    """Everything fieldwatch is configured with."""

    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    sensors: tuple[SensorSpec, ...] = dataclasses.field(default_factory=_paper_sensors)
    alarm: AlarmPolicy = dataclasses.field(default_factory=AlarmPolicy)
    moisture: MoistureConfig = dataclasses.field(default_factory=MoistureConfig)
    dispatch: DispatchConfig = dataclasses.field(default_factory=DispatchConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    storage: StorageConfig = dataclasses.field(default_factory=StorageConfig)
    service: ServiceConfig = dataclasses.field(default_factory=ServiceConfig)
    source: Path | None = None
    """The file this was read from; None for the built-in simulated configuration."""

    @classmethod
    def simulated(cls) -> Config:
        """The paper's study field with every device simulated: a 2000 x 1600 mm field, a
        rhombus path, five subfields S1..S5 with one sensor each, the dock on the path."""
        return cls(
            field=FieldConfig(
                params=AerialParams(field_mm=(2000.0, 1600.0), dock_mm=(1000.0, 1545.0)),
                camera=SIM,
            )
        )

    @property
    def simulated_devices(self) -> tuple[str, ...]:
        """Which devices are simulated twins: some of `robot`, `network`, `field`, `camera`."""
        out = []
        if self.robot.port == SIM:
            out.append("robot")
        if self.network.port == SIM:
            out.append("network")
        if self.field.camera == SIM:
            out.append("field")
        if self.camera.source == SIM:
            out.append("camera")
        return tuple(out)

    def sensor(self, subfield: str) -> SensorSpec:
        for spec in self.sensors:
            if spec.subfield == subfield:
                return spec
        raise KeyError(subfield)


# ---------------------------------------------------------------------------------------------
# Reading and checking.
# ---------------------------------------------------------------------------------------------


class _Bad(Exception):
    """One mistake at one key; turned into a ConfigError naming the file."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")


def _show(value: Any) -> str:
    """A value as it looks in TOML, for messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        # JSON's escapes are TOML's: control characters never break the one-line message.
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        text = "[" + ", ".join(_show(v) for v in value) + "]"
        return text if len(text) <= 60 else text[:57] + "...]"
    return str(value)


def _wrong(key: str, value: Any, expected: str) -> _Bad:
    return _Bad(key, f"{_show(value)} is not valid, expected {expected}")


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if tp is Path:
        return "a path (string)"
    if origin is Literal:
        return "one of " + ", ".join(_show(a) for a in typing.get_args(tp))
    if origin in (types.UnionType, typing.Union):
        parts = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_type_name(a) for a in parts)
    if origin is tuple:
        # "lists of 2 numbers" -> "a list of 2 numbers"
        return "a list" + _plural(tp).removeprefix("lists")
    return str(tp)


def _plural(tp: Any) -> str:
    """`numbers`, `lists of 2 numbers`, ...: what a list of `tp` holds, for messages."""
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"lists of {_plural(args[0])}"
        return f"lists of {len(args)} {_plural(args[0])}"
    return {bool: "booleans", int: "integers", float: "numbers", str: "strings"}.get(tp, f"{tp}s")


def _convert(value: Any, tp: Any, key: str) -> Any:
    """`value` from TOML as the dataclass field type `tp`, or `_Bad` naming the key."""
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        for option in options:
            try:
                return _convert(value, option, key)
            except _Bad:
                continue
        raise _wrong(key, value, _type_name(tp))
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            f = float(value)
            if math.isfinite(f):
                return f
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp is Path:
        if isinstance(value, str) and value.strip():
            return Path(value)
    elif origin is Literal:
        if isinstance(value, str) and value in typing.get_args(tp):
            return value
    elif origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, list):
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
            if len(value) == len(args):
                return tuple(
                    _convert(v, a, f"{key}[{i}]")
                    for i, (v, a) in enumerate(zip(value, args, strict=True))
                )
    else:  # pragma: no cover - a field type this reader does not know yet
        raise _Bad(key, f"cannot read a setting of type {tp}")
    raise _wrong(key, value, _type_name(tp))


def _unknown(key: str, name: str, known: list[str]) -> _Bad:
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    if close:
        return _Bad(key, f"unknown key (did you mean {close[0]}?)")
    return _Bad(key, f"unknown key; expected one of {', '.join(known)}")


def _key(name: str) -> str:
    """A key as TOML writes it: bare when it can be, else quoted with escapes."""
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else json.dumps(name, ensure_ascii=False)


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{_key(name)}" if prefix else _key(name)


Check = Callable[[Any], str | None]
"""A value check: None when fine, else what was expected."""


def _positive(v: Any) -> str | None:
    return None if v > 0 else "a number greater than 0"


def _non_negative(v: Any) -> str | None:
    return None if v >= 0 else "a number of 0 or more"


def _percent(v: Any) -> str | None:
    return None if 0 <= v <= 100 else "a percentage from 0 to 100"


def _baud(v: Any) -> str | None:
    return None if v in BAUD_RATES else "a baud rate: one of " + ", ".join(map(str, BAUD_RATES))


def _non_empty(v: Any) -> str | None:
    return None if str(v).strip() else "a non-empty string"


_ADDR64 = re.compile(r"[0-9A-Fa-f]{16}")
_NI = re.compile(r"[\x21-\x7e][\x20-\x7e]{0,19}")


def _node(v: str) -> str | None:
    if re.fullmatch(r"[0-9A-Fa-f]{9,15}|[0-9A-Fa-f]{17,}", v):
        # Legal as a node name, but far more likely an address with digits lost or added.
        return f"a 64-bit XBee address of exactly 16 hex digits (this has {len(v)})"
    if _ADDR64.fullmatch(v) or _NI.fullmatch(v):
        return None
    return "a 64-bit XBee address (16 hex digits) or a node identifier (NI, 1-20 characters)"


def _addr64(v: str) -> str | None:
    return None if _ADDR64.fullmatch(v) else "a 64-bit XBee address (16 hex digits)"


def _channel(v: str) -> str | None:
    return None if v.upper() in ("AD0", "AD1", "AD2", "AD3") else "one of AD0, AD1, AD2, AD3"


def _pair_positive(v: tuple[float, float]) -> str | None:
    return None if v[0] > 0 and v[1] > 0 else "two numbers greater than 0 (width, height)"


def _table(v: tuple[tuple[float, float], ...]) -> str | None:
    if not v:
        return None
    volts = [p[0] for p in v]
    if len(v) < 2 or len(set(volts)) != len(volts):
        return "at least two [volts, vwc_pct] points with different volts"
    if any(not 0 <= p[1] <= 100 for p in v):
        return "[volts, vwc_pct] points with vwc_pct from 0 to 100"
    return None


CHECKS: Mapping[str, Check] = {
    "field.field_mm": _pair_positive,
    "field.cell_mm": _positive,
    "field.robot_mm": _positive,
    "field.min_white": lambda v: None if 0 < v <= 1 else "a fraction in (0, 1]",
    "field.threshold": lambda v: None if v is None or 0 <= v <= 255 else "0..255 (or leave out)",
    "field.mm_per_px": _positive,
    "field.clearance_mm": _non_negative,
    "field.blur_mm": _non_negative,
    "field.flatten_mm": _non_negative,
    "field.tape_ratio": lambda v: None if 0 < v < 1 else "a fraction in (0, 1)",
    "field.min_field_frac": lambda v: None if 0 < v < 1 else "a fraction in (0, 1)",
    "field.marker_id": lambda v: None if 0 <= v <= 49 else "an ArUco 4x4_50 id from 0 to 49",
    "field.marker_mm_per_px": _positive,
    "field.edge_overhang_mm": _non_negative,
    "field.dock_heading_deg": lambda v: None if -360 <= v <= 360 else "degrees from -360 to 360",
    "robot.port": _non_empty,
    "robot.diameter_mm": _positive,
    "robot.speed_mm_s": _positive,
    "robot.spin_deg_s": _positive,
    "robot.mm_per_pulse": _positive,
    "robot.deg_per_pulse": _positive,
    "robot.ack_timeout_s": _positive,
    "robot.deadline_margin": lambda v: None if v >= 1 else "a factor of 1 or more",
    "robot.heartbeat_s": _positive,
    "robot.max_leg_mm": _positive,
    "robot.low_battery_v": _non_negative,
    "robot.baudrate": _baud,
    "network.port": _non_empty,
    "network.baudrate": _baud,
    "network.report_address": lambda v: None if v is None else _addr64(v),
    "sensors.subfield": _non_empty,
    "sensors.node": _node,
    "sensors.channel": _channel,
    "sensors.adc_bits": lambda v: None if 8 <= v <= 16 else "an ADC resolution of 8 to 16 bits",
    "sensors.vref_v": _positive,
    "sensors.divider": lambda v: None if v >= 1 else "a factor of 1 or more (1: no divider)",
    "sensors.dry_v": _positive,
    "sensors.wet_v": _positive,
    "sensors.wet_pct": lambda v: None if 0 < v <= 100 else "a percentage in (0, 100]",
    "sensors.table": _table,
    "sensors.min_plausible_v": _non_negative,
    "sensors.max_plausible_v": _positive,
    "sensors.name": _non_empty,
    "alarm.threshold_pct": _percent,
    "alarm.hysteresis_pct": _non_negative,
    "alarm.debounce": lambda v: None if v >= 1 else "an integer of 1 or more",
    "alarm.max_age_s": _positive,
    "moisture.viewpoints": lambda v: None if 1 <= v <= 50 else "an integer from 1 to 50",
    "dispatch.cooldown_s": _non_negative,
    "dispatch.refall_margin_pct": _percent,
    "camera.source": _non_empty,
    "camera.timeout_s": _positive,
    "camera.retries": lambda v: None if 0 <= v <= 20 else "an integer from 0 to 20",
    "service.max_clients": lambda v: None if v >= 1 else "an integer of 1 or more",
}
"""Value checks by `section.key` (sensors: for every entry)."""

positive: Check = _positive
"""The check of every `> 0` setting, for command-line options no config key sets."""


def _section_types() -> dict[str, type]:
    return {
        "field": AerialParams,
        "robot": RobotSpec,
        "network": NetworkConfig,
        "sensors": SensorSpec,
        "alarm": AlarmPolicy,
        "moisture": MoistureConfig,
        "dispatch": DispatchConfig,
        "camera": CameraConfig,
        "service": ServiceConfig,
    }


def setting_value(key: str, value: Any) -> Any:
    """`value` converted and checked exactly as the config file's `key` (`section.name`) is.

    For command-line options that set the same thing as a config key, so both accept the
    same values and say the same about the others: `ConfigError` with the config's words
    (`0 is not valid, expected a fraction in (0, 1]`), without the key.
    """
    section, _, name = key.partition(".")
    tp = typing.get_type_hints(_section_types()[section])[name]
    return checked_value(value, tp, CHECKS.get(key))


def checked_value(value: Any, tp: Any, check: Check | None) -> Any:
    """`value` as type `tp` passing `check`, in the config's words (see `setting_value`)."""
    try:
        converted = _convert(value, tp, "")
        problem = check(converted) if check is not None and converted is not None else None
    except _Bad as exc:
        raise ConfigError(str(exc).removeprefix(": ")) from None
    if problem:
        raise ConfigError(str(_wrong("", value, problem)).removeprefix(": "))
    return converted


def _build(
    cls: type,
    table: Any,
    section: str,
    key: str,
    *,
    extra: Mapping[str, Any] | None = None,
    required: frozenset[str] = frozenset(),
) -> tuple[Any, dict[str, Any]]:
    """A `cls` from a TOML table (its fields by name) plus the `extra` keys, converted.

    `section` names the CHECKS entries; `key` is the dotted path used in messages.
    Returns the instance and the converted extra values present in the table.
    """
    if not isinstance(table, dict):
        raise _wrong(key or section, table, "a table")
    hints = typing.get_type_hints(cls)
    own = [f.name for f in dataclasses.fields(cls) if f.init]
    extras = dict(extra or {})
    known = [*extras, *own]
    for name in table:
        if name not in known:
            raise _unknown(_join(key, name), name, known)
    for name in sorted(required):
        if name not in table:
            tp = extras.get(name, hints.get(name))
            raise _Bad(_join(key, name), f"missing, expected {_type_name(tp)}")
    values: dict[str, Any] = {}
    got_extra: dict[str, Any] = {}
    for name, raw in table.items():
        tp = extras[name] if name in extras else hints[name]
        value = _convert(raw, tp, _join(key, name))
        check = CHECKS.get(f"{section}.{name}")
        if check is not None and value is not None:
            problem = check(value)
            if problem:
                raise _wrong(_join(key, name), raw, problem)
        (got_extra if name in extras else values)[name] = value
    try:
        instance = cls(**values)
    except (TypeError, ValueError) as exc:  # a dataclass that checks itself
        raise _Bad(key or section, str(exc)) from None
    return instance, got_extra


def _resolve(base: Path, p: Path | None) -> Path | None:
    if p is None:
        return None
    p = p.expanduser()
    return p if p.is_absolute() else base / p


SECTIONS = (
    "field",
    "robot",
    "network",
    "sensors",
    "alarm",
    "moisture",
    "dispatch",
    "camera",
    "storage",
    "service",
)


def _parse(doc: dict[str, Any], base: Path) -> Config:
    for name in doc:
        if name not in SECTIONS:
            raise _unknown(_key(name), name, list(SECTIONS))

    # [field]
    params, extra = _build(
        AerialParams,
        doc.get("field", {}),
        "field",
        "field",
        extra={"image": Path, "camera": str},
    )
    image = _resolve(base, extra.get("image"))
    camera = extra.get("camera")
    if image is not None and camera is not None:
        raise _Bad("field", "give either image or camera, not both")
    if image is None and camera is None:
        raise _Bad(
            "field",
            'missing image or camera, expected an aerial image file or camera source (or "sim")',
        )
    if image is not None and not image.is_file():
        raise _Bad("field.image", f"{_show(str(extra['image']))}: no such file ({image})")
    if params.dock_mm is not None:
        w, h = params.field_mm
        x, y = params.dock_mm
        if not (0 <= x <= w and 0 <= y <= h):
            raise _wrong("field.dock_mm", [x, y], f"a point inside the field (0..{w:g}, 0..{h:g})")
    field_cfg = FieldConfig(params=params, image=image, camera=camera)

    # [robot]
    spec, extra = _build(
        RobotSpec,
        doc.get("robot", {}),
        "robot",
        "robot",
        extra={"port": str},
        required=frozenset({"port"}),
    )
    robot = RobotConfig(port=extra["port"], spec=spec)

    # [network]
    network, _ = _build(
        NetworkConfig, doc.get("network", {}), "network", "network", required=frozenset({"port"})
    )
    if network.report_address is not None:
        network = dataclasses.replace(network, report_address=network.report_address.upper())

    # [[sensors]]
    raw_sensors = doc.get("sensors")
    if raw_sensors is None:
        raise _Bad("sensors", "missing, expected one [[sensors]] table per subfield")
    if not isinstance(raw_sensors, list) or not all(isinstance(s, dict) for s in raw_sensors):
        raise _wrong("sensors", raw_sensors, "an array of tables, written [[sensors]]")
    if not raw_sensors:
        raise _Bad("sensors", "empty, expected one [[sensors]] table per subfield")
    sensors: list[SensorSpec] = []
    seen_sub: dict[str, int] = {}
    seen_node: dict[tuple[str, str], int] = {}
    seen_name: dict[str, int] = {}
    for i, table in enumerate(raw_sensors):
        key = f"sensors[{i}]"
        spec_s, _ = _build(
            SensorSpec, table, "sensors", key, required=frozenset({"subfield", "node"})
        )
        spec_s = dataclasses.replace(
            spec_s,
            channel=spec_s.channel.upper(),
            node=spec_s.node.upper() if _ADDR64.fullmatch(spec_s.node) else spec_s.node,
        )
        if not spec_s.table and spec_s.dry_v == spec_s.wet_v:
            raise _wrong(
                f"{key}.wet_v",
                table.get("wet_v", spec_s.wet_v),
                f"a voltage different from dry_v ({spec_s.dry_v:g} V)",
            )
        if spec_s.min_plausible_v >= spec_s.max_plausible_v:
            raise _wrong(
                f"{key}.max_plausible_v",
                table.get("max_plausible_v", spec_s.max_plausible_v),
                f"more than min_plausible_v ({spec_s.min_plausible_v:g} V)",
            )
        if spec_s.subfield in seen_sub:
            raise _wrong(
                f"{key}.subfield",
                spec_s.subfield,
                f"a subfield not already watched by sensors[{seen_sub[spec_s.subfield]}]",
            )
        ident = (spec_s.node.upper(), spec_s.channel)
        if ident in seen_node:
            raise _wrong(
                f"{key}.channel",
                spec_s.channel,
                f"a node and channel not already used by sensors[{seen_node[ident]}]",
            )
        if spec_s.position_mm is not None:
            w, h = params.field_mm
            x, y = spec_s.position_mm
            if not (0 <= x <= w and 0 <= y <= h):
                raise _wrong(
                    f"{key}.position_mm", [x, y], f"a point inside the field (0..{w:g}, 0..{h:g})"
                )
        if spec_s.name is not None and spec_s.name in seen_name:
            raise _wrong(
                f"{key}.name",
                spec_s.name,
                f"a name not already given by sensors[{seen_name[spec_s.name]}]",
            )
        if spec_s.name is not None:
            seen_name[spec_s.name] = i
        seen_sub[spec_s.subfield] = i
        seen_node[ident] = i
        sensors.append(spec_s)

    # [alarm], [moisture], [dispatch], [camera], [storage], [service]
    alarm, _ = _build(AlarmPolicy, doc.get("alarm", {}), "alarm", "alarm")
    moisture, _ = _build(MoistureConfig, doc.get("moisture", {}), "moisture", "moisture")
    calibration = _resolve(base, moisture.calibration)
    if calibration is not None and not calibration.is_file():
        raise _Bad(
            "moisture.calibration",
            f"{_show(str(moisture.calibration))}: no such file ({calibration})",
        )
    moisture = dataclasses.replace(moisture, calibration=calibration)
    dispatch, _ = _build(DispatchConfig, doc.get("dispatch", {}), "dispatch", "dispatch")
    camera, _ = _build(CameraConfig, doc.get("camera", {}), "camera", "camera")
    storage, _ = _build(StorageConfig, doc.get("storage", {}), "storage", "storage")
    storage = StorageConfig(data_dir=_resolve(base, storage.data_dir))
    service, _ = _build(ServiceConfig, doc.get("service", {}), "service", "service")
    service = dataclasses.replace(service, socket=_resolve(base, service.socket))

    return Config(
        field=field_cfg,
        robot=robot,
        network=network,
        sensors=tuple(sensors),
        alarm=alarm,
        moisture=moisture,
        dispatch=dispatch,
        camera=camera,
        storage=storage,
        service=service,
    )


def load_config(path: str | Path) -> Config:
    """Read and check one TOML configuration file.

    Raises `ConfigError` naming the file, the key (a dotted path such as
    `sensors[2].channel`), the value and what was expected.
    """
    p = Path(path).expanduser()
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML config file") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the config file ({exc.strerror})") from None
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not UTF-8 text, expected a TOML config file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    try:
        config = _parse(doc, p.resolve().parent)
    except _Bad as exc:
        raise ConfigError(f"{p}: {exc}") from None
    return dataclasses.replace(config, source=p)
