"""Python robots in the process fleet: admitted, validated, paused, killed and respawned
like the Rust swarm-agent, and counted the same way."""

import os

import foraging_swarm as fs
from conftest import EXAMPLES, ROBOTS, assert_clean, config_path

WALKER = os.path.join(EXAMPLES, "random_walker.py")
FORAGER = os.path.join(EXAMPLES, "forager_beacon.py")


def test_a_mixed_fleet_with_python_walkers_runs_to_the_end_in_lockstep():
    res = fs.run(config_path("symmetric"), agents=40, duration=60,
                 programs={"0..10": WALKER}, trace_every=10)
    c = res.counters
    assert res.summary["duration_s"] == 60.0
    assert (c["missed_deadlines"], c["rejected_messages"], c["dead_agents"]) == (0, 0, 0)
    # the walkers (slot 0 the initial beacon until its first step) report themselves as
    # foragers: never a beacon
    trace = res.trace
    walkers = (trace["agent"] < 10) & (trace["time_s"] > 0)
    last = trace["time_s"] == trace["time_s"].max()
    assert trace["time_s"].max() == 60.0 and last.sum() == 40
    assert walkers.sum() > 0 and set(trace["state"][walkers]) <= {"F1", "F2"}
    assert_clean(res)


def test_a_mixed_fleet_with_python_walkers_runs_to_the_end_in_realtime():
    res = fs.run(config_path("symmetric"), agents=40, duration=40, clock="realtime", speed=20,
                 programs={"0..10": WALKER})
    rt = res.fleet["realtime"]
    assert rt["simulated_s"] >= 39.0, rt
    assert res.counters["dead_agents"] == 0
    assert_clean(res)


def test_a_killed_python_robot_is_counted_dead_and_its_respawn_admitted():
    cfg = fs.Config.load(config_path("symmetric"), {
        "failures.crash": [{"at": 10.0, "agents": [3], "respawn_after": 5.0}],
        "failures.n_off": 2, "failures.tau_off": 5.0,
    }, agents=12, duration=40)
    res = fs.run(cfg, programs={"all": WALKER})
    c = res.counters
    assert c["dead_agents"] == 1 and c["respawned_agents"] == 1, c
    events = [e["event"] for e in res.fleet["slots"][3]["events"]]
    assert "crashed" in events and "respawn_admitted" in events, events
    assert c["missed_deadlines"] == 0
    assert_clean(res)


def test_a_python_robot_sending_malformed_uplinks_is_rejected_and_counted_not_fatal():
    res = fs.run(config_path("symmetric"), agents=20, duration=30,
                 programs={"5": os.path.join(ROBOTS, "bad_uplinks.py")})
    c = res.counters
    assert c["rejected_messages"] >= 20, c
    assert c["dead_agents"] == 0
    reasons = res.fleet["transport"]["rejected_by_reason"]
    assert reasons[0] > 0 and reasons[1] > 0, reasons  # non_finite, speed_too_high
    assert_clean(res)


def test_the_python_forager_and_beacon_rules_find_food_when_every_robot_is_python():
    res = fs.run(config_path("symmetric"), agents=40, duration=300, seed=1,
                 programs={"all": FORAGER})
    s = res.summary
    assert s["first_food_time_s"] is not None and s["trips"] >= 1, s
    assert s["beacons_final"] > 0
    assert res.counters["dead_agents"] == 0
    assert_clean(res)
