"""Moisture calibration profiles: reading and writing them (TOML), and fitting their curves."""

from __future__ import annotations

import csv
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomli_w

from core.errors import CalibrationError, InputError
from core.imageio import read_image
from core.moisture import measure
from core.soil_profile import (
    FitStats,
    HsvBox,
    MaskRanges,
    Profile,
    monotonic_problem,
)

DEFAULT_PROFILE_NAME = "paper-table2.toml"


@dataclass(frozen=True)
class Fit:
    """A least-squares calibration curve and how well it predicts."""

    coefficients: tuple[float, ...]
    order: int
    mse: float
    """Mean squared error on the samples it was fitted to (VWC %²)."""
    loo_mse: float
    """Leave-one-out mean squared error: each sample predicted by a curve fitted without it."""
    r2: float
    gray_range: tuple[float, float]
    n: int
    candidates: tuple[tuple[int, float], ...] = ()
    """(order, leave-one-out MSE) of each order considered."""
    rejected: tuple[str, ...] = ()
    """Why orders were not considered, one sentence each."""

    @property
    def stats(self) -> FitStats:
        return FitStats(order=self.order, n=self.n, mse=self.mse, loo_mse=self.loo_mse, r2=self.r2)


# -- TOML -------------------------------------------------------------------------------------

_TOP_KEYS = {
    "soil",
    "coefficients",
    "gray_range",
    "normalization",
    "card_rect",
    "card_gray",
    "card_tolerance",
    "min_soil_fraction",
    "fitted_at",
    "fitted_from",
    "mask",
    "stats",
}
_REQUIRED = ("soil", "coefficients", "gray_range")


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CalibrationError(f"{key}: expected a number, got {value!r}")
    return float(value)


def _numbers(value: Any, key: str, count: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, list) or (count is not None and len(value) != count):
        what = f"a list of {count} numbers" if count is not None else "a list of numbers"
        raise CalibrationError(f"{key}: expected {what}, got {value!r}")
    return tuple(_number(v, key) for v in value)


def _text(value: Any, key: str) -> str:
    if not isinstance(value, str):
        raise CalibrationError(f"{key}: expected a string, got {value!r}")
    return value


def _int_pair(value: Any, key: str) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise CalibrationError(f"{key}: expected two integers [lo, hi], got {value!r}")
    return (value[0], value[1])


def _table(value: Any, key: str, allowed: set[str]) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise CalibrationError(f"{key}: expected a table")
    for k in value:
        if k not in allowed:
            raise CalibrationError(
                f"{key}.{k}: unknown key (expected {', '.join(sorted(allowed))})"
            )
    return value


def _mask_from(data: Any) -> MaskRanges:
    default = MaskRanges()
    table = _table(data, "mask", {"soil", "plants", "bright", "shadow", "edge_px"})
    boxes: dict[str, Any] = {}
    for name in ("soil", "plants", "bright", "shadow"):
        if name not in table:
            boxes[name] = getattr(default, name)
            continue
        key = f"mask.{name}"
        box = _table(table[name], key, {"h", "s", "v"})
        for axis in ("h", "s", "v"):
            if axis not in box:
                raise CalibrationError(f"{key}.{axis}: missing")
        boxes[name] = HsvBox(*(_int_pair(box[a], f"{key}.{a}") for a in ("h", "s", "v")))
    edge = table.get("edge_px", default.edge_px)
    if isinstance(edge, bool) or not isinstance(edge, int):
        raise CalibrationError(f"mask.edge_px: expected an integer, got {edge!r}")
    return MaskRanges(**boxes, edge_px=edge)


def _stats_from(data: Any) -> FitStats:
    table = _table(data, "stats", {"order", "n", "mse", "loo_mse", "r2"})
    for k in ("order", "n", "mse", "loo_mse", "r2"):
        if k not in table:
            raise CalibrationError(f"stats.{k}: missing")
    for k in ("order", "n"):
        if isinstance(table[k], bool) or not isinstance(table[k], int):
            raise CalibrationError(f"stats.{k}: expected an integer, got {table[k]!r}")
    return FitStats(
        order=table["order"],
        n=table["n"],
        mse=_number(table["mse"], "stats.mse"),
        loo_mse=_number(table["loo_mse"], "stats.loo_mse"),
        r2=_number(table["r2"], "stats.r2"),
    )


def profile_from_dict(data: Mapping[str, Any]) -> Profile:
    """A profile from parsed TOML; `CalibrationError` naming the key when it is invalid."""
    for k in data:
        if k not in _TOP_KEYS:
            raise CalibrationError(f"{k}: unknown key")
    for k in _REQUIRED:
        if k not in data:
            raise CalibrationError(f"{k}: missing")
    kwargs: dict[str, Any] = {
        "soil": _text(data["soil"], "soil"),
        "coefficients": _numbers(data["coefficients"], "coefficients"),
        "gray_range": _numbers(data["gray_range"], "gray_range", 2),
    }
    if "normalization" in data:
        kwargs["normalization"] = _text(data["normalization"], "normalization")
    if "card_rect" in data:
        kwargs["card_rect"] = _numbers(data["card_rect"], "card_rect", 4)
    for k in ("card_gray", "card_tolerance", "min_soil_fraction"):
        if k in data:
            kwargs[k] = _number(data[k], k)
    for k in ("fitted_at", "fitted_from"):
        if k in data:
            kwargs[k] = _text(data[k], k)
    if "mask" in data:
        kwargs["mask"] = _mask_from(data["mask"])
    if "stats" in data:
        kwargs["stats"] = _stats_from(data["stats"])
    return Profile(**kwargs)


def load_profile(path: str | Path) -> Profile:
    """Read a profile TOML file; `CalibrationError` naming the file and the bad key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{p}: no such profile file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read profile ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{p}: not valid TOML ({exc})") from None
    try:
        return profile_from_dict(data)
    except CalibrationError as exc:
        raise CalibrationError(f"{p}: {exc}") from None


def default_profile() -> Profile:
    """The shipped profile with the paper's curve (Table II), for grey 98..109, no normalisation."""
    text = resources.files("core").joinpath("profiles", DEFAULT_PROFILE_NAME).read_text("utf-8")
    return profile_from_dict(tomllib.loads(text))


def profile_to_dict(p: Profile) -> dict[str, Any]:
    """The TOML table of a profile (what `load_profile` reads back)."""

    def box(b: HsvBox) -> dict[str, list[int]]:
        return {"h": list(b.h), "s": list(b.s), "v": list(b.v)}

    data: dict[str, Any] = {
        "soil": p.soil,
        "normalization": p.normalization,
        "coefficients": [float(c) for c in p.coefficients],
        "gray_range": [float(g) for g in p.gray_range],
        "card_rect": [float(v) for v in p.card_rect],
        "card_gray": float(p.card_gray),
        "card_tolerance": float(p.card_tolerance),
        "min_soil_fraction": float(p.min_soil_fraction),
        "fitted_at": p.fitted_at,
        "fitted_from": p.fitted_from,
    }
    if p.stats is not None:
        s = p.stats
        data["stats"] = {"order": s.order, "n": s.n, "mse": s.mse, "loo_mse": s.loo_mse, "r2": s.r2}
    data["mask"] = {
        "edge_px": p.mask.edge_px,
        "soil": box(p.mask.soil),
        "plants": box(p.mask.plants),
        "bright": box(p.mask.bright),
        "shadow": box(p.mask.shadow),
    }
    return data


def profile_to_toml(p: Profile) -> str:
    """The profile as TOML text, with a comment saying what it is."""
    header = (
        f"# fieldwatch moisture calibration for soil {p.soil!r}: VWC % = polynomial in mean grey.\n"
        "# Valid only with the normalisation and mask it was fitted with.\n"
    )
    text = tomli_w.dumps(profile_to_dict(p))
    # tomli_w puts every array on several lines; numbers read better on one.
    text = _NUMBER_ARRAY.sub(
        lambda m: "[" + ", ".join(v.strip().rstrip(",") for v in m[1].splitlines()) + "]", text
    )
    return header + text


_NUMBER_ARRAY = re.compile(r"\[\n((?:[ ]+[-+0-9.eEinfa]+,\n)+)\]")


# -- fitting ----------------------------------------------------------------------------------


def _polyfit(x: np.ndarray, y: np.ndarray, order: int) -> np.ndarray:
    # Centre x so order 2 over grey ~100 is well conditioned, then expand back to powers of x.
    mid = float(x.mean())
    return _shift(np.polyfit(x - mid, y, order), mid)


def _shift(c: np.ndarray, mid: float) -> np.ndarray:
    """Coefficients of p(x - mid) in powers of x, highest first, as many as `c` has."""
    coeffs = np.asarray(np.poly1d(c)(np.poly1d([1.0, -mid])).coeffs, dtype=float)
    # poly1d drops leading zeros; keep the order the caller asked for.
    out = np.zeros(len(c))
    out[len(c) - len(coeffs) :] = coeffs
    return out


def _loo_mse(x: np.ndarray, y: np.ndarray, order: int) -> float:
    errors = np.empty(len(x))
    keep = np.ones(len(x), dtype=bool)
    for i in range(len(x)):
        keep[i] = False
        c = _polyfit(x[keep], y[keep], order)
        errors[i] = y[i] - np.polyval(c, x[i])
        keep[i] = True
    return float(np.mean(errors**2))


def fit(
    grays: Sequence[float], vwcs: Sequence[float], order: int | Literal["auto"] = "auto"
) -> Fit:
    """Least-squares VWC % = polynomial(mean grey) of order 1 or 2.

    `auto` tries both and keeps the one with the lower leave-one-out error (in-sample error
    always favours the higher order); an order whose curve turns inside the grey range is
    never chosen. An order needs at least order + 2 samples at distinct grey levels (order + 1
    to fit, one more to leave out).
    """
    x = np.asarray(grays, dtype=float)
    y = np.asarray(vwcs, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise CalibrationError("fit: expected as many grey levels as VWC values")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise CalibrationError("fit: samples must be finite numbers")
    if order == "auto":
        orders = [1, 2]
    elif order in (1, 2):
        orders = [int(order)]
    else:
        raise CalibrationError(f"order: expected auto, 1 or 2, got {order!r}")
    distinct = len(np.unique(x))
    lo, hi = (float(x.min()), float(x.max())) if x.size else (0.0, 0.0)
    usable: list[tuple[int, float, np.ndarray]] = []
    rejected: list[str] = []
    for k in orders:
        if distinct < k + 2:
            rejected.append(
                f"order {k} needs at least {k + 2} samples at distinct grey levels, got {distinct}"
            )
            continue
        c = _polyfit(x, y, k)
        problem = monotonic_problem(c, lo, hi)
        if problem is not None:
            rejected.append(f"order {k}: the curve {problem}")
            continue
        usable.append((k, _loo_mse(x, y, k), c))
    if not usable:
        raise CalibrationError("cannot fit a calibration: " + "; ".join(rejected))
    # Ties go to the lower order: it is the simpler curve.
    k, loo, c = min(usable, key=lambda t: (t[1], t[0]))
    residuals = y - np.polyval(c, x)
    ss_res = float(np.sum(residuals**2))
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return Fit(
        coefficients=tuple(float(v) for v in c),
        order=k,
        mse=ss_res / len(x),
        loo_mse=loo,
        r2=1.0 - ss_res / ss_tot if ss_tot > 0 else 0.0,
        gray_range=(lo, hi),
        n=len(x),
        candidates=tuple((kk, ll) for kk, ll, _ in usable),
        rejected=tuple(rejected),
    )


def profile_from_fit(
    f: Fit,
    *,
    soil: str,
    fitted_at: str,
    fitted_from: str,
    base: Profile | None = None,
) -> Profile:
    """A profile carrying the fitted curve, with the mask and normalisation of `base`."""
    b = base if base is not None else default_profile()
    return Profile(
        soil=soil,
        coefficients=f.coefficients,
        gray_range=f.gray_range,
        mask=b.mask,
        normalization=b.normalization,
        card_rect=b.card_rect,
        card_gray=b.card_gray,
        card_tolerance=b.card_tolerance,
        min_soil_fraction=b.min_soil_fraction,
        fitted_at=fitted_at,
        fitted_from=fitted_from,
        stats=f.stats,
    )


# -- samples ----------------------------------------------------------------------------------


def _row_number(text: str, what: str, where: str, lo: float, hi: float) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CalibrationError(f"{where}: {what} {text!r} is not a number") from None
    if not (math.isfinite(value) and lo <= value <= hi):
        raise CalibrationError(f"{where}: {what} {value:g} is outside {lo:g}..{hi:g}")
    return value


def read_samples(
    csv_path: str | Path, profile_for_images: Profile | None = None
) -> list[tuple[float, float]]:
    """(mean grey, VWC %) pairs from a CSV with a `mean_gray,vwc_pct` or `image,vwc_pct` header.

    Image paths are relative to the CSV's folder; each image's grey is measured with the mask
    and normalisation of `profile_for_images` (default: the shipped profile). Blank lines and
    lines starting with `#` are skipped. A bad row raises `CalibrationError` naming its line.
    """
    path = Path(csv_path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such samples file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot read samples ({exc})") from None
    profile = profile_for_images if profile_for_images is not None else default_profile()
    rows = [
        (n, r)
        for n, r in enumerate(csv.reader(text.splitlines()), start=1)
        if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")
    ]
    if not rows:
        raise CalibrationError(f"{path}: no samples (expected a mean_gray,vwc_pct header)")
    header_line, header = rows[0]
    names = [c.strip().lower() for c in header]
    if names not in (["mean_gray", "vwc_pct"], ["image", "vwc_pct"]):
        raise CalibrationError(
            f"{path} line {header_line}: expected a header mean_gray,vwc_pct or image,vwc_pct,"
            f" got {','.join(header)!r}"
        )
    from_images = names[0] == "image"
    samples: list[tuple[float, float]] = []
    for line, row in rows[1:]:
        where = f"{path} line {line}"
        if len(row) != 2:
            raise CalibrationError(f"{where}: expected 2 fields, got {len(row)}")
        first, second = row[0].strip(), row[1].strip()
        vwc = _row_number(second, "vwc_pct", where, 0.0, 100.0)
        if from_images:
            if not first:
                raise CalibrationError(f"{where}: empty image path")
            try:
                frame = read_image(path.parent / first)
            except InputError as exc:
                raise CalibrationError(f"{where}: {exc}") from None
            m = measure(frame, profile)
            if m.mean_gray is None:
                raise CalibrationError(f"{where}: {first}: no grey level ({m.detail})")
            gray = m.mean_gray
        else:
            gray = _row_number(first, "mean_gray", where, 0.0, 255.0)
        samples.append((gray, vwc))
    if not samples:
        raise CalibrationError(f"{path}: no samples after the header")
    return samples
