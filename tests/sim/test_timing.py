"""The step's wall time by vehicles in the network: each step in the bin of its count."""

from __future__ import annotations

from sim.pipeline.timing import CROWD_EDGES, StageTimes


def test_each_step_goes_to_the_bin_of_its_vehicles() -> None:
    times = StageTimes()
    for vehicles in (0, 49, 50, 2000, CROWD_EDGES[-1] + 5000):
        times.start()
        times.lap("truth")
        times.end_step(vehicles)
    steps = {CROWD_EDGES[i]: b[0] for i, b in enumerate(times.by_crowd) if b[0]}
    assert steps == {0: 2, 50: 1, 1750: 1, CROWD_EDGES[-1]: 1}
    assert times.steps == 5 and times.vehicle_steps == 49 + 50 + 2000 + CROWD_EDGES[-1] + 5000
    assert sum(b[1] for b in times.by_crowd) == times.vehicle_steps
    # a step's time is from its start to its last lap: the stages' sum, in the bins' sum
    assert sum(b[2] for b in times.by_crowd) == sum(times.ns.values())
