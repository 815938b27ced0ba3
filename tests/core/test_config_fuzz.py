"""Whatever a config file holds, loading it gives a Config or one ConfigError, nothing else."""

from __future__ import annotations

import copy
import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import given
from hypothesis import strategies as st

from core.config import load_config
from core.errors import ConfigError
from core.sensors import SensorSpec

BASE: dict[str, Any] = {
    "field": {"camera": "sim"},
    "robot": {"port": "sim"},
    "network": {"port": "sim"},
    "sensors": [{"subfield": "S1", "node": "0013A20041A70001"}],
}

SECTION_KEYS = {
    "field": ["field_mm", "cell_mm", "threshold", "dock_mm", "min_white", "image", "camera"],
    "robot": ["port", "protocol", "speed_mm_s", "baudrate", "deadline_margin"],
    "network": ["port", "mode", "report_address", "baudrate"],
    "alarm": ["threshold_pct", "hysteresis_pct", "debounce", "max_age_s"],
    "moisture": ["calibration", "viewpoints", "quick"],
    "dispatch": ["auto", "cooldown_s", "refall_margin_pct"],
    "camera": ["source", "timeout_s", "retries"],
    "storage": ["data_dir"],
    "service": ["socket"],
}
SENSOR_KEYS = [f.name for f in dataclasses.fields(SensorSpec)]

scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def load(doc: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fw.toml"
        path.write_text(tomli_w.dumps(doc), encoding="utf-8")
        try:
            load_config(path)
        except ConfigError as exc:
            assert "\n" not in str(exc)
            assert str(exc).startswith(str(path))


@given(
    section=st.sampled_from(sorted(SECTION_KEYS)),
    data=st.data(),
    value=values,
)
def test_any_value_at_any_known_key(section: str, data: st.DataObject, value: Any) -> None:
    key = data.draw(st.sampled_from(SECTION_KEYS[section]))
    doc = copy.deepcopy(BASE)
    doc.setdefault(section, {})[key] = value
    load(doc)


@given(key=st.sampled_from(SENSOR_KEYS), value=values)
def test_any_value_at_any_sensor_key(key: str, value: Any) -> None:
    doc = copy.deepcopy(BASE)
    doc["sensors"][0][key] = value
    load(doc)


@given(doc=st.dictionaries(st.text(max_size=8), values, max_size=4))
def test_any_document(doc: dict[str, Any]) -> None:
    load(doc)
