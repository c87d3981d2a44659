"""The three-agent scene of the peer-check and agent-health tests (one definition for test_health, test_peers
and test_relocalisation): a 10 m square, one target, three agents 1 m apart, d_min 0.5, steps of DT."""

BASE = {
    "name": "t",
    "workspace": [[0, 0], [10, 0], [10, 10], [0, 10]],
    "targets": [[[1, 1], [3, 1], [3, 3], [1, 3]]],
    "agents": {"positions": [[4, 5], [5, 5], [6, 5]], "sensor_radius": 1.0, "max_speed": 0.5},
    "controller": {"d_min": 0.5},
}
DT = 0.05
