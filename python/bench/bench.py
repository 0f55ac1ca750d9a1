"""The Python package's benchmark (docs/benchmarks.md, "Python"):

1. the overhead of the Python API over the command line for a 50-seed batch
   (``orchestrator sim CONFIG --runs 50`` against ``fs.sim(CONFIG, runs=50)`` with its runs
   table, in alternation);
2. a fleet of 101 Python robots in lockstep (``python/examples/forager_beacon.py`` in every
   slot, all released at step 0): its real-time factor, against the same fleet of Rust
   agents;
3. the per-step latency of a Python robot against a Rust one: a 2-agent fleet (a beacon and
   a forager, one round trip each per step) of each kind, wall time per step.

    python python/bench/bench.py [--rounds 3] [--bin-dir target/release]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import foraging_swarm as fs
from foraging_swarm import _bin

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CONFIG = os.path.join(ROOT, "configs", "symmetric.toml")
FORAGER = "python:" + os.path.join(ROOT, "python", "examples", "forager_beacon.py")


def cli_batch(orchestrator, runs):
    t0 = time.perf_counter()
    subprocess.run([orchestrator, "sim", CONFIG, "--runs", str(runs)], check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def py_batch(runs):
    t0 = time.perf_counter()
    res = fs.sim(CONFIG, runs=runs)
    res.runs  # the table too
    return time.perf_counter() - t0


def fleet(orchestrator, program, agents, duration):
    with tempfile.TemporaryDirectory() as out:
        subprocess.run([orchestrator, "run", CONFIG, "--agents", str(agents), "--duration",
                        str(duration), "--set", "swarm.release_per_step=1000", "--program",
                        f"all={program}", "--python", sys.executable, "--out", out],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        f = json.load(open(os.path.join(out, "fleet.json")))
        s = json.load(open(os.path.join(out, "summary.json")))[0]
        steps = duration / s.get("tau", 1.0)
        return f["realtime_factor"], f["startup_s"], s["timing"]["wall_time_s"] / steps, s


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--bin-dir", default=None)
    a = ap.parse_args()
    orch = _bin.find("orchestrator", a.bin_dir)
    print(f"orchestrator: {orch}; load average {os.getloadavg()[0]:.1f}")
    cli, py = [], []
    for _ in range(a.rounds):
        cli.append(cli_batch(orch, 50))
        py.append(py_batch(50))
    mc, mp = statistics.median(cli), statistics.median(py)
    print(f"50-seed batch: CLI {min(cli):.3f}-{max(cli):.3f} s (median {mc:.3f}), "
          f"Python {min(py):.3f}-{max(py):.3f} s (median {mp:.3f}); overhead {100 * (mp / mc - 1):+.1f} %")
    for name, prog in (("Rust", "rust"), ("Python", FORAGER)):
        rtf = [fleet(orch, prog, 101, 300)[:2] for _ in range(a.rounds)]
        print(f"N = 101 lockstep, 300 s, {name} robots: real-time factor "
              f"{min(r for r, _ in rtf):.1f}-{max(r for r, _ in rtf):.1f}x, start-up "
              f"{min(s for _, s in rtf):.2f}-{max(s for _, s in rtf):.2f} s")
    for name, prog in (("Rust", "rust"), ("Python", FORAGER)):
        per = [fleet(orch, prog, 2, 5000)[2] * 1e6 for _ in range(a.rounds)]
        print(f"N = 2 lockstep (a beacon and a forager, one round trip each per step), {name}: "
              f"{min(per):.0f}-{max(per):.0f} us per step (median {statistics.median(per):.0f})")


if __name__ == "__main__":
    main()
