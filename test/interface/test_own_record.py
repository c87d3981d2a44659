"""covctl run measures its own controller only (tools/graph.py OwnSteps): which status messages are its own."""

from __future__ import annotations

from coverage_controller.tools.graph import OwnSteps

S = 1_000_000_000


def test_the_controllers_messages_have_its_writers_sequence_as_step_and_a_fake_does_not() -> None:
    own = OwnSteps()
    taken = [own.take(k, k, k * S // 20) for k in range(1, 101)]
    assert all(taken)
    # a fake at 20 Hz copying the controller's step + 1: its writer's sequence starts at 1
    assert not any(own.take(100 + j, j, (100 + j) * S // 20) for j in range(1, 41))
    assert own.accepted == 100 and own.refused == 40 and own.last == 100


def test_a_fake_numbering_by_its_own_sequence_passes_only_after_the_controller_fell_silent() -> None:
    own = OwnSteps()
    for k in range(1, 201):
        assert own.take(k, k, k * S // 20)
    t = 200 * S // 20
    assert not own.take(1, 1, t + S // 20)                 # a restart while the controller speaks: refused
    assert not own.take(2, 2, t + 2 * S // 20)
    assert own.take(1, 1, t + 2 * S)                       # silent for 2 s: a restarted controller
    assert own.take(2, 2, t + 2 * S + S // 20) and own.last == 2


def test_without_sequence_numbers_every_message_is_taken_and_counted_as_unverified() -> None:
    own = OwnSteps()
    assert own.take(5, None) and own.take(3, None)
    assert own.unverified == 2 and own.refused == 0


def test_covctl_run_says_what_it_left_out() -> None:
    from coverage_controller.tools.graph import foreign_lines

    metrics = {"foreign_publishers": {"/coverage/status": {"refused": 43, "unverified": 0, "publishers": ["/fake"]},
                                      "/diagnostics": {"refused": 0, "unverified": 0, "publishers": ["/fake"]}}}
    assert foreign_lines(metrics) == ["warning: 43 messages on /coverage/status were not the controller's own "
                                      "(other publishers there: /fake): left out of the metrics"]
    assert foreign_lines({}) == []
