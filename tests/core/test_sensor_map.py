"""Sensors tied to subfields by where they are buried: the config keys and the matching."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.aerial import build_field_map
from core.config import load_config
from core.errors import ConfigError, InputError
from core.grid import FieldMap, Subfield
from core.sensor_map import match_sensors, sensor_cells, subfield_at
from core.sensors import SensorSpec
from hardware.sim.aerial_image import paper_scene, render_aerial


def hand_map() -> FieldMap:
    """6 x 8 cells of 50 mm: S1 on the left three columns, S2 on the right three, path
    between (columns 3 and 4)."""
    soil = np.zeros((6, 8), np.int16)
    soil[:, :3] = 1
    soil[:, 5:] = 2
    subs = tuple(
        Subfield(f"S{k}", np.argwhere(soil == k), (2.5, 1.0 if k == 1 else 6.0), ()) for k in (1, 2)
    )
    return FieldMap(
        navigable=soil == 0, cell_mm=50.0, field_mm=(400.0, 300.0), subfields=subs, soil=soil
    )


def spec(subfield: str, x: float, y: float, node: str = "0013A20041A70001") -> SensorSpec:
    return SensorSpec(subfield=subfield, node=node, position_mm=(x, y), name="bed")


def test_the_subfield_at_a_point() -> None:
    fmap = hand_map()
    assert subfield_at(fmap, 60.0, 100.0) == "S1"
    assert subfield_at(fmap, 330.0, 20.0) == "S2"
    # On a path cell at a bed's edge, the beds of the four nearest cell centres decide.
    assert subfield_at(fmap, 160.0, 100.0) == "S1"
    assert subfield_at(fmap, 200.0, 100.0) is None  # the middle of the path
    assert subfield_at(fmap, 500.0, 100.0) is None  # off the map


def test_sensors_in_their_own_subfields_are_placed() -> None:
    fmap = hand_map()
    places = match_sensors(
        fmap, [spec("S1", 60.0, 100.0), spec("S2", 330.0, 20.0, "SOIL-2"), SensorSpec("S3", "N3")]
    )
    assert [p.found for p in places] == ["S1", "S2", None]
    assert places[0].cell == (2, 1) and places[2].cell is None
    assert sensor_cells(places) == {"S1": (2, 1), "S2": (0, 6)}


def test_a_sensor_in_another_subfield_is_an_error_naming_it_where_and_what() -> None:
    fmap = hand_map()
    with pytest.raises(InputError) as err:
        match_sensors(fmap, [spec("S1", 60.0, 100.0), spec("S1", 330.0, 20.0, "SOIL-2")])
    text = str(err.value)
    assert "sensors[1] (node SOIL-2) at (330, 20) mm lies in subfield S2" in text
    assert "its subfield is S1" in text and "\n" not in text


def test_a_sensor_on_the_path_is_outside_every_subfield() -> None:
    with pytest.raises(InputError, match=r"sensors\[0\] .* at \(200, 100\) mm lies outside every"):
        match_sensors(hand_map(), [spec("S1", 200.0, 100.0)])


def test_a_sensor_between_two_beds_is_refused() -> None:
    soil = np.zeros((2, 2), np.int16)
    soil[0, 0], soil[1, 1] = 1, 2
    subs = tuple(Subfield(f"S{k}", np.argwhere(soil == k), (0.0, 0.0), ()) for k in (1, 2))
    fmap = FieldMap(
        navigable=soil == 0, cell_mm=50.0, field_mm=(100.0, 100.0), subfields=subs, soil=soil
    )
    with pytest.raises(InputError, match="between subfields S1 and S2"):
        match_sensors(fmap, [spec("S1", 55.0, 45.0)])


def test_on_the_paper_field_the_true_bed_centres_match_their_subfields() -> None:
    image, truth = render_aerial(paper_scene(rotation_deg=8.0, noise_sigma=4.0))
    fmap = build_field_map(image)
    labels = truth.soil_labels(10.0)
    specs = []
    for k, sid in enumerate(truth.subfield_ids, start=1):
        ys, xs = np.nonzero(labels == k)
        specs.append(spec(sid, (xs.mean() + 0.5) * 10.0, (ys.mean() + 0.5) * 10.0, f"N{k}"))
    assert [p.found for p in match_sensors(fmap, specs)] == list(truth.subfield_ids)
    # Swapped in the config: S1's sensor is really in S2's bed.
    swapped = [
        SensorSpec("S1", "N1", position_mm=specs[1].position_mm),
        SensorSpec("S2", "N2", position_mm=specs[0].position_mm),
    ]
    with pytest.raises(InputError, match="lies in subfield S2, but its subfield is S1"):
        match_sensors(fmap, swapped)


# -- the config keys --------------------------------------------------------------------------

BASE = """
[field]
camera = "sim"
[robot]
port = "sim"
[network]
port = "sim"
"""


def config(tmp_path: Path, *sensors: str) -> Path:
    p = tmp_path / "fw.toml"
    p.write_text(BASE + "".join(f"[[sensors]]\n{s}\n" for s in sensors), encoding="utf-8")
    return p


def test_position_and_name_are_read(tmp_path: Path) -> None:
    c = load_config(
        config(
            tmp_path,
            'subfield = "S1"\nnode = "N1"\nposition_mm = [300, 250.5]\nname = "north bed"',
            'subfield = "S2"\nnode = "N2"',
        )
    )
    assert c.sensors[0].position_mm == (300.0, 250.5) and c.sensors[0].name == "north bed"
    assert c.sensors[1].position_mm is None and c.sensors[1].name is None


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        (
            "position_mm = [2500, 100]",
            "sensors[0].position_mm: [2500.0, 100.0] is not valid, expected a point inside "
            "the field (0..2000, 0..1600)",
        ),
        (
            "position_mm = [1, 2, 3]",
            "sensors[0].position_mm: [1, 2, 3] is not valid, expected a list of 2 numbers",
        ),
        ('position_mm = "middle"', 'sensors[0].position_mm: "middle" is not valid'),
        ('name = "  "', 'sensors[0].name: "  " is not valid, expected a non-empty string'),
        ("name = 7", "sensors[0].name: 7 is not valid, expected a string"),
    ],
)
def test_bad_positions_and_names_name_key_value_and_expectation(
    tmp_path: Path, entry: str, message: str
) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(config(tmp_path, f'subfield = "S1"\nnode = "N1"\n{entry}'))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_two_sensors_may_not_share_a_name(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r'sensors\[1\]\.name: "bed" is not valid, expected a '):
        load_config(
            config(
                tmp_path,
                'subfield = "S1"\nnode = "N1"\nname = "bed"',
                'subfield = "S2"\nnode = "N2"\nname = "bed"',
            )
        )
