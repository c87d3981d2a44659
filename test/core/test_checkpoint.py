"""The detected and explored maps in a file: written atomically, read back exactly, refused when not this map's."""

import numpy as np
import pytest

from coverage_controller.core.checkpoint import load_maps, save_maps
from coverage_controller.core.detected import DetectedMap, SensorReport
from coverage_controller.core.errors import StateError
from coverage_controller.core.grid import Raster

WS = [[0, 0], [10, 0], [10, 10], [0, 10]]


def _map(ws=WS) -> DetectedMap:
    return DetectedMap(Raster.over(ws, 0.05), Raster.over(ws, 0.25))


def test_a_map_comes_back_exactly_and_the_file_is_replaced_whole(tmp_path) -> None:
    m = _map()
    ring = np.array([[4.0, 4.0], [5.0, 4.0], [5.0, 5.0], [4.0, 5.0]])
    m.update_many([SensorReport(agent=0, origin=(4.5, 4.5), radius=1.0, detected=True, polygons=(ring,)),
                   SensorReport(agent=1, origin=(8.0, 8.0), radius=1.0, detected=False)])
    path = tmp_path / "state.npz"
    save_maps(path, m, t=12.5, scenario="s")
    save_maps(path, m, t=13.0, scenario="s")             # over the old one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.npz"]      # no temporary file left
    back = _map()
    assert load_maps(path, back, scenario="s") == 13.0
    np.testing.assert_array_equal(back.detected, m.detected)
    np.testing.assert_array_equal(back.explored, m.explored)
    assert back.detected.any() and back.unexplored_area() == m.unexplored_area()


def test_a_checkpoint_of_another_map_or_no_checkpoint_is_refused_in_one_line(tmp_path) -> None:
    path = tmp_path / "state.npz"
    save_maps(path, _map(), t=1.0, scenario="a")
    with pytest.raises(StateError, match="not this controller's"):
        load_maps(path, _map([[0, 0], [12, 0], [12, 10], [0, 10]]))
    with pytest.raises(StateError, match="of scenario 'a', not 'b'"):
        load_maps(path, _map(), scenario="b")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(StateError, match="not a controller checkpoint"):
        load_maps(tmp_path / "junk.npz", _map())
    with pytest.raises(FileNotFoundError):
        load_maps(tmp_path / "none.npz", _map())
