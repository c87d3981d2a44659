"""map_server files and OccupancyGrid: read as nav2's map_server reads them, round trips, bad maps refused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from PIL import Image

from coverage_controller.core.world_map import MapError, WorldMap
from coverage_controller.interface.map_io import (
    load_map_file,
    map_to_occupancy_grid,
    occupancy_grid_to_map,
    read_map_yaml,
    save_map_file,
)


def _write(tmp_path: Path, pixels: np.ndarray, *, name: str = "m.pgm", mode_img: str = "L", **meta: object) -> Path:
    Image.fromarray(pixels, mode=mode_img).save(tmp_path / name)
    doc: dict[str, object] = {"image": name, "resolution": 0.05, "origin": [-1.0, 2.0, 0.0], "negate": 0,
                              "occupied_thresh": 0.65, "free_thresh": 0.25}
    doc.update(meta)
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return p


# pixel values 0 (black), 50, 128, 200, 230, 254, 255 and what map_server makes of them
_GREYS = np.array([[0, 50, 128, 200, 230, 254, 255]], dtype=np.uint8)


def _expected(grey: np.ndarray, mode: str, negate: bool, free: float = 0.25, occ_t: float = 0.65) -> np.ndarray:
    shade = grey / 255.0
    occ = shade if negate else 1.0 - shade
    out = np.full(grey.shape, -1, dtype=int)
    for idx, o in np.ndenumerate(occ):
        if mode == "raw":
            v = round(shade[idx] * 255)
            out[idx] = v if 0 <= v <= 100 else -1
        elif occ_t < o:
            out[idx] = 100
        elif o < free:
            out[idx] = 0
        elif mode == "scale":
            out[idx] = int(np.rint((o - free) / (occ_t - free) * 100.0))
    return out


@pytest.mark.parametrize("mode", ["trinary", "scale", "raw"])
@pytest.mark.parametrize("negate", [0, 1])
def test_every_mode_reads_pixels_as_map_server(tmp_path: Path, mode: str, negate: int) -> None:
    pixels = np.vstack([_GREYS, _GREYS[:, ::-1]])
    m = load_map_file(_write(tmp_path, pixels, mode=mode, negate=negate))
    assert m.values is not None and m.values.shape == (2, 7)
    # the image's top row is the map's last row
    np.testing.assert_array_equal(m.values[1], _expected(_GREYS[0], mode, bool(negate)))
    np.testing.assert_array_equal(m.values[0], _expected(_GREYS[0, ::-1], mode, bool(negate)))


def test_known_trinary_values(tmp_path: Path) -> None:
    m = load_map_file(_write(tmp_path, _GREYS))
    # occ = 1 - shade: 0 -> 1.0 (occupied), 50 -> 0.80, 128 -> 0.498 (unknown), 200 -> 0.216 (free), ...
    assert m.values is not None
    assert m.values[0].tolist() == [100, 100, -1, 0, 0, 0, 0]


def test_alpha_in_trinary_and_scale(tmp_path: Path) -> None:
    rgba = np.zeros((1, 3, 4), dtype=np.uint8)
    rgba[0, :, :3] = 254
    rgba[0, :, 3] = [255, 128, 0]
    p = _write(tmp_path, rgba, name="m.png", mode_img="RGBA")
    tri = load_map_file(p)
    # trinary averages the opacity in: (3 * 254 + a) / 4 / 255 -> occ 0.0029, 0.127, 0.25
    assert tri.values is not None and tri.values[0].tolist() == [0, 0, -1]
    doc = yaml.safe_load(p.read_text())
    doc["mode"] = "scale"
    p.write_text(yaml.safe_dump(doc))
    sc = load_map_file(p)
    assert sc.values is not None and sc.values[0].tolist() == [0, -1, -1]


def test_rgb_is_the_mean_of_its_channels(tmp_path: Path) -> None:
    rgb = np.array([[[255, 255, 0], [255, 0, 0]]], dtype=np.uint8)       # shade 2/3 (occ 0.33), 1/3 (occ 0.67)
    m = load_map_file(_write(tmp_path, rgb, name="m.png", mode_img="RGB"))
    assert m.values is not None and m.values[0].tolist() == [-1, 100]


def test_round_trip_through_a_saved_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    occ = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(13, 17), p=[0.2, 0.6, 0.2])
    w = WorldMap.from_occupancy(occ, width=17, height=13, resolution=0.1, origin=(-2.5, 4.0))
    p = save_map_file(w, tmp_path / "saved.yaml")
    back = load_map_file(p)
    assert back.resolution == 0.1 and back.origin == (-2.5, 4.0, 0.0) and back.mode == "trinary"
    assert back.values is not None
    np.testing.assert_array_equal(back.values, occ)
    w2 = back.world_map()
    np.testing.assert_array_equal(w2.free, w.free)
    np.testing.assert_array_equal(w2.origin, w.origin)


def test_occupancy_grid_round_trip() -> None:
    occ = np.zeros((4, 6), dtype=np.int8)
    occ[1, 2:5] = 100
    occ[3, 0] = -1
    w = WorldMap.from_occupancy(occ, width=6, height=4, resolution=0.25, origin=(1.0, -3.0))
    msg = map_to_occupancy_grid(w, stamp=Time(sec=3), frame_id="map")
    assert msg.info.width == 6 and msg.info.height == 4 and msg.header.frame_id == "map"
    back = occupancy_grid_to_map(msg)
    np.testing.assert_array_equal(back.occupancy, occ)
    assert back.resolution == 0.25 and back.origin.tolist() == [1.0, -3.0]
    assert not back.free[3, 0]
    assert occupancy_grid_to_map(msg, unknown_free=True).free[3, 0]


def test_relative_and_absolute_image_paths(tmp_path: Path) -> None:
    p = _write(tmp_path, _GREYS)
    assert read_map_yaml(p).image == tmp_path / "m.pgm"
    doc = yaml.safe_load(p.read_text())
    doc["image"] = str(tmp_path / "m.pgm")
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "a.yaml").write_text(yaml.safe_dump(doc))
    assert load_map_file(sub / "a.yaml").values is not None


@pytest.mark.parametrize("change, says", [
    ({"image": "absent.pgm"}, "no such file"),
    ({"image": ""}, "'image' must be a non-empty"),
    ({"resolution": 0}, "resolution must be a positive finite"),
    ({"resolution": -0.05}, "resolution must be a positive finite"),
    ({"resolution": ".nan"}, "'resolution' must be a number"),
    ({"origin": [float("nan"), 0.0, 0.0]}, "origin must be finite"),
    ({"origin": [float("inf"), 0.0, 0.0]}, "origin must be finite"),
    ({"origin": [0.0, 0.0]}, "'origin' must be three numbers"),
    ({"origin": [0.0, 0.0, 0.5]}, "rotated map"),
    ({"mode": "fancy"}, "mode must be one of"),
    ({"negate": "yes please"}, "'negate' must be"),
    ({"free_thresh": 1.5}, "free_thresh must be in 0..1"),
])
def test_bad_maps_are_refused_with_one_line(tmp_path: Path, change: dict[str, object], says: str) -> None:
    p = _write(tmp_path, _GREYS, **change)
    with pytest.raises(MapError) as e:
        load_map_file(p).world_map()
    assert says in str(e.value) and "\n" not in str(e.value)


def test_missing_keys_and_no_free_cell(tmp_path: Path) -> None:
    p = _write(tmp_path, np.zeros((3, 3), dtype=np.uint8))            # all black: all occupied
    with pytest.raises(MapError, match="no free cell"):
        load_map_file(p).world_map()
    doc = yaml.safe_load(p.read_text())
    del doc["negate"]
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(MapError, match="missing key 'negate'"):
        read_map_yaml(p)
    (tmp_path / "bad.yaml").write_text("image: [unclosed")
    with pytest.raises(MapError, match="not YAML"):
        read_map_yaml(tmp_path / "bad.yaml")
    with pytest.raises(MapError, match="cannot read the map file"):
        read_map_yaml(tmp_path / "nope.yaml")
    (tmp_path / "junk.pgm").write_bytes(b"not an image")
    doc["negate"] = 0
    doc["image"] = "junk.pgm"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(MapError, match="cannot read it"):
        load_map_file(p)


def test_world_map_refuses_bad_numbers() -> None:
    ok = np.zeros(4, dtype=np.int8)
    for kw, says in [({"resolution": 0.0}, "resolution"), ({"resolution": math.inf}, "resolution"),
                     ({"origin": (math.nan, 0.0)}, "origin"), ({"width": 3}, "values for"),
                     ({"free_max": 101}, "free_max")]:
        args: dict[str, object] = {"width": 2, "height": 2, "resolution": 0.1, "origin": (0.0, 0.0)}
        args.update(kw)
        with pytest.raises(MapError, match=says):
            WorldMap.from_occupancy(ok, **args)  # type: ignore[arg-type]
    with pytest.raises(MapError, match="outside -1..100"):
        WorldMap.from_occupancy(np.array([0, 0, 0, 101]), width=2, height=2, resolution=0.1, origin=(0, 0))
