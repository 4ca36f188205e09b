"""sim_node's auto_reset over a real rclpy graph: after an episode ends, the next one (same task,
next seed) starts auto_reset_delay sim seconds later, again and again; off (the default) the sim
holds after its episode; and lockstep, which waits for a task runner's resets, refuses it."""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("mix3d_msgs.msg", reason="mix3d_msgs not built (colcon build in ros2_ws)")

from mix3d_msgs.msg import EpisodeEvent  # noqa: E402

from sim_graph import DT, from_time, sim_graph, wait_for  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]
SIM = dict(task="stack_blocks", seed=3, image_size=48, real_time_factor=4.0, max_steps=5)


def _events(probe, kind: int) -> list:
    with probe.lock:
        return [e for e in probe.events if e.event == kind]


def test_auto_reset_starts_the_next_seed_after_the_delay():
    with sim_graph(**SIM, auto_reset=True, auto_reset_delay=0.6) as (sim, probe):
        wait_for(lambda: len(_events(probe, EpisodeEvent.START)) >= 3, 60, what="three episodes")
        starts, ends = _events(probe, EpisodeEvent.START), _events(probe, EpisodeEvent.END)
        assert [e.seed for e in starts[:3]] == [3, 4, 5] and {e.task for e in starts} == {"stack_blocks"}
        assert len({e.episode_id for e in starts}) == len(starts)
        for end, nxt in zip(ends, starts[1:]):  # each END, then the next START after the delay
            assert end.steps == 5 and end.episode_id != nxt.episode_id
            pause = from_time(nxt.header.stamp) - from_time(end.header.stamp)
            assert 0.6 - 1e-6 <= pause <= 0.6 + 3 * DT, pause


def test_without_auto_reset_the_sim_holds_after_its_episode():
    with sim_graph(**SIM) as (sim, probe):
        wait_for(lambda: _events(probe, EpisodeEvent.END), 30, what="the episode's end")
        t_end = probe.now()
        probe.joints_after(t_end + 10 * DT)  # the sim keeps running (holding) ...
        assert len(_events(probe, EpisodeEvent.START)) == 1 and sim.episode_done  # ... without a new episode


def test_lockstep_refuses_auto_reset():
    from sim_bridge.ros.sim_node import SimNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ValueError, match="excludes lockstep"):
            SimNode(context=ctx, lockstep=True, auto_reset=True, image_size=48)
    finally:
        rclpy.shutdown(context=ctx)
