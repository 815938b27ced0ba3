"""`fieldwatch calibrate`: fit a moisture calibration profile from samples of known moisture."""

from __future__ import annotations

import argparse
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from console.output import print_json
from core.calibration import (
    Fit,
    default_profile,
    fit,
    profile_from_fit,
    profile_to_dict,
    profile_to_toml,
    read_samples,
)
from core.errors import InputError
from core.soil_profile import DEFAULT_CARD_GRAY, NORMALIZATIONS, Profile


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit a moisture calibration from samples",
        description="Fit VWC % as a polynomial in mean grey from a CSV of mean_gray,vwc_pct"
        " or image,vwc_pct rows (image paths relative to the CSV).",
    )
    p.add_argument("samples", metavar="SAMPLES.csv")
    p.add_argument(
        "--order",
        choices=("auto", "1", "2"),
        default="auto",
        help="polynomial order; auto chooses by leave-one-out cross-validation",
    )
    p.add_argument("--soil", metavar="NAME", help="soil name (default: the CSV's file name)")
    p.add_argument(
        "--normalize",
        choices=NORMALIZATIONS,
        default="none",
        help="luminosity normalisation the images were (and must be) measured with",
    )
    p.add_argument(
        "--card",
        metavar="X,Y,W,H",
        help="grey card rectangle as fractions of the frame (default 0,0.88,0.12,0.12)",
    )
    p.add_argument(
        "--card-gray",
        type=float,
        default=DEFAULT_CARD_GRAY,
        metavar="G",
        help=f"grey level the card must read (default {DEFAULT_CARD_GRAY:g}, an 18 %% card)",
    )
    p.add_argument("--out", metavar="PROFILE", help="write the profile TOML here")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(run=run)


def _card_rect(text: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(v) for v in parts)
    except ValueError:
        raise InputError(f"--card {text!r}: expected four numbers X,Y,W,H") from None
    if len(values) != 4:
        raise InputError(f"--card {text!r}: expected four numbers X,Y,W,H")
    return values  # type: ignore[return-value]


def _base_profile(args: argparse.Namespace) -> Profile:
    """The shipped mask with the normalisation asked for: used to measure images and kept."""
    base = default_profile()
    changes: dict[str, Any] = {"normalization": args.normalize, "card_gray": args.card_gray}
    if args.card is not None:
        changes["card_rect"] = _card_rect(args.card)
    return replace(base, **changes)


def _equation(coefficients: tuple[float, ...]) -> str:
    order = len(coefficients) - 1
    terms = []
    for i, c in enumerate(coefficients):
        power = order - i
        x = {0: "", 1: " g"}.get(power, f" g^{power}")
        sign = "-" if c < 0 else "+"
        terms.append((sign, f"{abs(c):.5g}{x}"))
    first_sign, first = terms[0]
    text = ("-" if first_sign == "-" else "") + first
    return "vwc_pct = " + text + "".join(f" {s} {t}" for s, t in terms[1:])


def _report(f: Fit) -> list[str]:
    lines = [_equation(f.coefficients)]
    tried = ", ".join(f"order {k}: {loo:.4g}" for k, loo in f.candidates)
    lines.append(f"order {f.order} from {f.n} samples (leave-one-out MSE {tried})")
    lines.extend(f"not used: {why}" for why in f.rejected)
    lines.append(
        "coefficients (highest order first): " + ", ".join(f"{c:.6g}" for c in f.coefficients)
    )
    lines.append(
        f"MSE {f.mse:.4g}  LOO MSE {f.loo_mse:.4g}  R² {f.r2:.4f}"
        f"  grey range {f.gray_range[0]:.2f}..{f.gray_range[1]:.2f}"
    )
    return lines


def run(args: argparse.Namespace) -> int:
    base = _base_profile(args)
    samples_path = Path(args.samples)
    samples = read_samples(samples_path, base)
    order: int | str = args.order if args.order == "auto" else int(args.order)
    result = fit([g for g, _ in samples], [v for _, v in samples], order)  # type: ignore[arg-type]
    profile = profile_from_fit(
        result,
        soil=args.soil or samples_path.stem,
        fitted_at=datetime.now(UTC).isoformat(timespec="seconds"),
        fitted_from=samples_path.name,
        base=base,
    )
    if args.out is not None:
        out = Path(args.out)
        try:
            out.write_text(profile_to_toml(profile), encoding="utf-8")
        except OSError as exc:
            raise InputError(f"{out}: cannot write profile ({exc.strerror})") from None
    if args.json:
        print_json(
            {
                "order": result.order,
                "coefficients": list(result.coefficients),
                "mse": result.mse,
                "loo_mse": result.loo_mse,
                "r2": result.r2,
                "gray_range": list(result.gray_range),
                "n": result.n,
                "candidates": [{"order": k, "loo_mse": loo} for k, loo in result.candidates],
                "rejected": list(result.rejected),
                "profile": profile_to_dict(profile),
                "out": args.out,
            }
        )
    elif args.out is not None:
        print("\n".join(_report(result)))
        print(f"wrote {args.out}")
    else:
        # The report as TOML comments, so stdout redirected to a file is a valid profile.
        print("\n".join(f"# {line}" for line in _report(result)))
        print(profile_to_toml(profile), end="")
    return 0
