"""The engine from Python: the same runs as the command line, the GIL released."""

import os
import threading
import time

import numpy as np

import foraging_swarm as fs
from conftest import cli, config_path


def test_a_50_seed_batch_gives_the_same_runs_table_as_the_command_line(orchestrator, tmp_path):
    cli(orchestrator, "sim", config_path("symmetric"), "--runs", 50, "--duration", 100,
        "--out", tmp_path)
    res = fs.sim(config_path("symmetric"), runs=50, duration=100)
    with open(tmp_path / "runs.csv") as f:
        assert res.runs_csv() == f.read()
    assert res.runs == fs.read_table(tmp_path / "runs.csv")
    assert list(res.runs["seed"]) == list(range(1, 51))
    assert res.runs["trips"].dtype == np.int64
    assert np.isnan(res.runs["first_food_time_s"]).sum() == sum(
        s["first_food_time_s"] is None for s in res.summaries)


def test_one_run_gives_the_summary_trips_and_trace_of_the_command_line(orchestrator, tmp_path):
    cli(orchestrator, "sim", config_path("symmetric"), "--agents", 40, "--seed", 3,
        "--trace-every", 50, "--controller", "extended", "--out", tmp_path)
    cfg = fs.Config.load(config_path("symmetric"), agents=40, seed=3, controller="extended")
    res = fs.sim(cfg, trace_every=50)
    s = res.summary
    assert s["seed"] == 3 and s["trips"] == len(res.trips)
    assert res.trips == fs.read_table(tmp_path / "trips.csv")
    assert res.trace == fs.read_table(tmp_path / "trace.csv")
    assert set(res.trace["state"]) <= {"B", "F1", "F2"}


def test_the_random_baseline_has_no_beacons():
    res = fs.sim(config_path("symmetric"), runs=2, agents=30, duration=60, baseline="random")
    assert all(s["beacons_final"] == 0 for s in res.summaries)
    assert list(res.trips.columns) == ["seed", "agent", "time_s", "from", "to"]


def test_a_batch_runs_with_the_gil_released():
    # another thread counts while the batch is inside the native call: with the GIL held
    # for the call it could not run a single Python line there
    state = {"running": False, "ticks": 0}
    done = threading.Event()

    def count():
        while not done.is_set():
            if state["running"]:
                state["ticks"] += 1
            time.sleep(0.001)

    t = threading.Thread(target=count)
    t.start()
    time.sleep(0.01)
    state["running"] = True
    fs.sim(config_path("symmetric"), runs=16, duration=600)
    state["running"] = False
    done.set()
    t.join()
    assert state["ticks"] >= 3, state


def test_a_study_returns_its_runs_table(tmp_path):
    study = tmp_path / "tiny.toml"
    study.write_text(f"""
title = "tiny"
base = "{config_path('symmetric')}"
runs = 2
duration = 60.0
metric_window = [30.0, 60.0]
set = {{ "swarm.agents" = 20 }}
[[grid]]
name = "eps"
axes = [{{ key = "controller.epsilon", values = [0.01, 0.5] }}]
""")
    table = fs.study(study, out=tmp_path / "results")
    assert len(table) == 4
    assert sorted(set(table["controller.epsilon"])) == [0.01, 0.5]
    assert list(table["seed"]) == [1, 2, 1, 2] or sorted(table["seed"]) == [1, 1, 2, 2]
    assert "nav_delay_all_s" in table.columns
    assert os.path.exists(tmp_path / "results" / "runs.csv")
