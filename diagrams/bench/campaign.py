"""``botlab bench campaign``: campaign throughput with 1 and with 2 local Dask workers.

Throughput is simulated seconds per wall-clock second over a batch of campaign runs, from the
first submission to the last result. Each run is the campaign's own task (`run_one`: sample,
check, simulate, judge) on the stock robot let go at 5 deg, with nothing varied but the noise
seed, so the figure carries every per-run cost a campaign pays.
The clusters' start and one warm-up run per worker (imports, first diagram) are left out: they
are paid once per campaign, not per run. Each figure is the median of interleaved batches. The
target is near-linear scaling, 2 workers at least 1.7 times 1; the machine must have two free
cores for that.
"""

import json as json_module
import statistics
import time

from botlab.diagrams.dask_pool import (
    dask_client,
    run_tasks,
)
from botlab.diagrams.tumbler.studies.campaign import run_one
from botlab.systems.config import dump_config
from botlab.systems.tumbler.config import TumblerConfig

TARGET_SPEEDUP = 1.7
# Issue 17: a campaign of 1,000 runs of 10 s on 2 workers within 5 minutes on this machine.
CAMPAIGN_RUNS, CAMPAIGN_RUN_SEC, TARGET_CAMPAIGN_MIN = 1000, 10.0, 5.0


def bench_job(duration_sec: float) -> dict:
    """The campaign job of the benchmark: the stock robot, 5 deg, ``duration_sec`` long."""
    return {"vary": {"tilt_deg": 5.0, "duration_sec": float(duration_sec)},
            "source": "botlab bench campaign", "base_yaml": dump_config(TumblerConfig()),
            "seed": 0, "timeout_sec": 3600.0}


def bench_run(index: int, job: dict) -> tuple[float, float, float]:
    """One benchmark run (a Dask task): the campaign's `run_one`; returns simulated, CPU and
    wall-clock seconds.

    Raises:
        RuntimeError: The run did not complete (a benchmark of failing runs would mislead).
    """
    cpu = time.thread_time()
    record = run_one(index, job)
    if record["status"] != "ok":
        raise RuntimeError(f"benchmark run {index}: {record['status']}: {record['error']}")
    return record["sim_s"], time.thread_time() - cpu, record["wall_s"]


def _warm_up(client, duration_sec: float) -> None:
    """One short run on every worker: imports and the first diagram are not per-run costs."""
    warm = bench_job(min(duration_sec, 0.5))
    futures = [client.submit(bench_run, 1000 + w, warm, workers=[address], pure=False)
               for w, address in enumerate(client.scheduler_info()["workers"])]
    client.gather(futures)


def _batch(client, workers: int, runs: int, job: dict) -> dict:
    """One timed batch of ``runs`` runs."""
    done, errors = [], []

    def on_result(item, result, error):
        if error is not None:
            errors.append(error)
        else:
            done.append(result)

    started = time.perf_counter()
    run_tasks(client, bench_run, list(range(runs)),
              [f"botlab-bench-{workers}-{time.time_ns()}-{i}" for i in range(runs)],
              on_result, common=job)
    wall = time.perf_counter() - started
    if errors:
        raise RuntimeError(f"{len(errors)} of {runs} benchmark runs failed: {errors[0]}")
    simulated = sum(d[0] for d in done)
    # CPU over wall time inside the runs: below 1 when a neighbour takes the cores.
    cpu_share = sum(d[1] for d in done) / sum(d[2] for d in done)
    return {"simulated_s": simulated, "wall_s": wall, "sim_s_per_wall_s": simulated / wall,
            "cpu_share": cpu_share}


def bench_campaign(json: bool = False, runs: int = 8, duration_sec: float = CAMPAIGN_RUN_SEC,
                   rounds: int = 3) -> dict:
    """Measures and prints campaign throughput with 1 and 2 local workers.

    Args:
        json: Print one JSON object instead of text.
        runs: Runs per batch.
        duration_sec: Simulated seconds per run.
        rounds: Batches per worker count; each figure is their median.

    Returns:
        ``one_worker`` and ``two_workers`` (each with ``sim_s_per_wall_s``), ``speedup`` and
        ``target_speedup``.
    """
    job = bench_job(duration_sec)
    batches = {1: [], 2: []}
    # Both clusters up at once and their batches interleaved, so that a neighbour's load on a
    # shared machine falls on both alike; each figure is the median of the rounds.
    with dask_client(workers=1) as one_client, dask_client(workers=2) as two_client:
        clients = {1: one_client, 2: two_client}
        for client in clients.values():
            _warm_up(client, duration_sec)
        for _ in range(rounds):
            for workers, client in clients.items():
                batches[workers].append(_batch(client, workers, runs, job))

    def figure(workers):
        rates = [b["sim_s_per_wall_s"] for b in batches[workers]]
        return {"workers": workers, "runs": runs, "rounds": rounds,
                "sim_s_per_wall_s": statistics.median(rates), "min": min(rates),
                "max": max(rates), "simulated_s": batches[workers][0]["simulated_s"],
                "wall_s": statistics.median(b["wall_s"] for b in batches[workers]),
                "cpu_share": statistics.median(b["cpu_share"] for b in batches[workers])}

    one, two = figure(1), figure(2)
    # Whole runs were timed (building, simulating, summarizing), so the throughput carries the
    # per-run costs of a campaign of runs this long.
    projected_min = CAMPAIGN_RUNS * CAMPAIGN_RUN_SEC / two["sim_s_per_wall_s"] / 60.0
    result = {"benchmark": "campaign", "duration_s": duration_sec, "runs": runs,
              "one_worker": one, "two_workers": two,
              "speedup": two["sim_s_per_wall_s"] / one["sim_s_per_wall_s"],
              "target_speedup": TARGET_SPEEDUP,
              "campaign_1000_runs_min": projected_min,
              "target_campaign_1000_runs_min": TARGET_CAMPAIGN_MIN}
    if json:
        print(json_module.dumps(result, indent=2))
    else:
        print(f"benchmark: campaign ({runs} runs of {duration_sec:g} simulated s each)")
        for label, figure in (("1 worker ", one), ("2 workers", two)):
            print(f"  {label}  {figure['sim_s_per_wall_s']:7.1f} simulated s per wall s  "
                  f"(median of {rounds}: {figure['simulated_s']:.0f} s in "
                  f"{figure['wall_s']:.1f} s; range {figure['min']:.1f} - {figure['max']:.1f})")
        print(f"  speedup    {result['speedup']:7.2f}x  (target >= {TARGET_SPEEDUP}x)")
        print(f"  {CAMPAIGN_RUNS:,} runs of {CAMPAIGN_RUN_SEC:g} s on 2 workers: "
              f"{projected_min:.1f} min at this throughput (target <= "
              f"{TARGET_CAMPAIGN_MIN:g} min)")
        share = two["cpu_share"]
        if share < 0.9:
            print(f"  note: the two workers got {100 * share:.0f} % of a core each inside their "
                  f"runs (1 worker: {100 * one['cpu_share']:.0f} %); the machine is busy and "
                  f"the speedup is understated")
    return result
