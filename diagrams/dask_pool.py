"""The Dask pool every study runs its simulations on: a client (a LocalCluster of this machine,
or a cluster's scheduler), a task pool that keeps one task per worker thread, and a progress
line for long runs. It imports no robot.

Who can reach a run: the LocalCluster's scheduler, workers and dashboard listen on the loopback
interface only (127.0.0.1), so a campaign on a laptop on a shared network publishes nothing to
it; ``dashboard_address`` (``--dashboard-address``) opens the dashboard wider when asked. A
cluster elsewhere (``--scheduler``) is reached with Dask's own settings, TLS among them.
"""

import collections
import contextlib
import logging
import re
import sys
import time
from dataclasses import dataclass

from botlab.systems.config import ConfigError

# The interface every listener of a LocalCluster binds to.
LOOPBACK = "127.0.0.1"
# The dashboard: this machine only, on any free port.
DEFAULT_DASHBOARD_ADDRESS = f"{LOOPBACK}:0"
# How long to wait for a --scheduler to answer (Dask's own default is 30 s).
DEFAULT_CONNECT_TIMEOUT_SEC = 5.0


@dataclass
class ClusterOptions:
    """Where a study runs: a LocalCluster of ``workers`` processes, or the ``scheduler``'s."""

    # Address of an existing Dask scheduler (tcp://host:8786, tls://...); None: a LocalCluster.
    scheduler: str | None = None
    workers: int = 2
    connect_timeout_sec: float = DEFAULT_CONNECT_TIMEOUT_SEC
    # HOST:PORT of the LocalCluster's dashboard (and the scheduler's HTTP endpoints).
    dashboard_address: str = DEFAULT_DASHBOARD_ADDRESS


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int = 2,
                cluster: ClusterOptions | None = None):
    """A Dask client: on the cluster at ``scheduler``, or on a new LocalCluster of this machine.

    The LocalCluster has ``workers`` processes of one thread each (the simulations hold the GIL),
    listens on the loopback interface only (its dashboard at ``cluster.dashboard_address``),
    and is closed, with its processes, when the block ends. A task whose worker dies is tried
    once more and then reported as failed (KilledWorker); `TaskPool` keeps no task waiting on
    a worker, so a death cannot count against an innocent task.

    Args:
        scheduler: Address of an existing scheduler (ignored with ``cluster``).
        workers: LocalCluster size (ignored with ``cluster``).
        cluster: All the options at once.

    Raises:
        ValueError: ``workers`` is below 1.
        ConfigError: The scheduler did not answer within ``cluster.connect_timeout_sec`` (or
            its address is malformed); the message names the address.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    cluster = cluster or ClusterOptions(scheduler=scheduler, workers=workers)
    if cluster.scheduler:
        try:
            client = Client(cluster.scheduler, timeout=cluster.connect_timeout_sec)
        except Exception as error:  # noqa: BLE001 - OSError, TimeoutError, ValueError, ...
            reason = " ".join(str(error).split()) or type(error).__name__
            raise ConfigError(
                f"--scheduler {cluster.scheduler}: no Dask scheduler answered within "
                f"{cluster.connect_timeout_sec:g} s ({reason})") from error
        with client:
            yield client
        return
    workers = cluster.workers
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    dashboard = cluster.dashboard_address or DEFAULT_DASHBOARD_ADDRESS
    settings = {"distributed.scheduler.allowed-failures": 1,
                # The workers' profiler samples their stacks every 10 ms, on the cores the
                # simulations need; a campaign has no use for it.
                "distributed.worker.profile.enabled": False,
                "distributed.admin.system-monitor.gil.enabled": False,
                # Fewer wake-ups of every process's event loop (on two cores the scheduler's
                # idle load is felt): nothing to steal with one task per thread, and the loop
                # watchdog and system monitor need not run 50 and 2 times a second.
                "distributed.scheduler.work-stealing": False,
                "distributed.admin.tick.interval": "500ms",
                "distributed.admin.system-monitor.interval": "2s"}
    with dask.config.set(settings), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                         host=LOOPBACK, dashboard_address=dashboard,
                         silence_logs=logging.ERROR) as local, \
            Client(local) as client:
        yield client


class TaskPool:
    """Tasks on a Dask cluster, at most one per worker thread at a time, results as they come.

    Keeping no more tasks on the cluster than it has threads means that a worker process that
    dies (Drake aborts the process on some contact-solver failures) takes down only the task it
    was running, not others waiting on it: the scheduler charges a worker's death to every task
    assigned to it. The cost is a scheduler round trip between tasks, a few milliseconds.

    Usage: ``submit`` items, then iterate; the loop may ``submit`` more.
    """

    def __init__(self, client, function, common=None, limit: int | None = None):
        """
        Args:
            client: A Dask client.
            function: A module-level function ``function(item, common)`` (the workers import
                it by name).
            common: A second argument, the same for every task (sent with each, so it needs
                no worker to keep it).
            limit: Tasks on the cluster at once; None: the cluster's thread count.
        """
        from dask.distributed import as_completed

        self._client, self._function, self._common = client, function, common
        self._limit = limit or max(1, sum(client.nthreads().values()))
        self._waiting: collections.deque = collections.deque()
        self._running: dict = {}
        self._done = as_completed()

    def submit(self, item, key: str, tag=None) -> None:
        """Queues ``function(item, common)`` under the unique Dask ``key``."""
        self._waiting.append((item, key, tag))
        self._fill()

    def _fill(self) -> None:
        while self._waiting and len(self._running) < self._limit:
            item, key, tag = self._waiting.popleft()
            future = self._client.submit(self._function, item, self._common, key=key,
                                         pure=False)
            self._running[future.key] = (tag, item, future)
            self._done.add(future)

    def __iter__(self):
        """Yields ``(tag, item, result, error)`` as tasks finish; ``error`` is the exception
        when the task failed on the cluster (its worker died), else None."""
        try:
            while self._running:
                future = next(self._done)
                tag, item, _ = self._running.pop(future.key)
                try:
                    result, error = future.result(), None
                except Exception as failure:  # noqa: BLE001 - a dead worker: this task's result
                    result, error = None, failure
                future.release()
                yield tag, item, result, error
                self._fill()
        finally:
            self._client.cancel([future for _, _, future in self._running.values()])
            self._running.clear()
            self._waiting.clear()


def run_tasks(client, function, items: list, keys: list[str], on_result, common=None) -> None:
    """Runs ``function(item, common)`` for every item on the cluster (a `TaskPool`).

    Args:
        client: A Dask client.
        function: A module-level function (the workers import it by name).
        items: One argument per task.
        keys: One unique Dask key per task.
        on_result: Called as ``on_result(item, result, error)`` in the order tasks finish;
            ``error`` is the exception when the task failed on the cluster (its worker died),
            else None.
        common: A second argument shared by every task.
    """
    pool = TaskPool(client, function, common)
    for item, key in zip(items, keys, strict=True):
        pool.submit(item, key)
    for _, item, result, error in pool:
        on_result(item, result, error)


def run_seeded(function, items: list, common: dict, label: str, client=None,
               scheduler: str | None = None, workers: int = 2, progress: bool = True,
               local: bool = False) -> list:
    """Runs ``function(item, common)`` for seeded items (each a dict with a ``seed``) and returns
    the results in the items' order, with a progress line.

    On ``client``, on a cluster started for the call (``scheduler`` or ``workers``), or, with
    ``local``, in this process. A run that fails on the cluster fails the whole call.
    """
    results: list = [None] * len(items)
    bar = TextProgress(label, len(items), enabled=progress)
    if local:
        for i, item in enumerate(items):
            results[i] = function(item, common)
            bar.update("done")
    else:
        index = {item["seed"]: i for i, item in enumerate(items)}

        def collect(item, result, error):
            if error is not None:
                raise RuntimeError(f"run {item['seed']} failed: {error}")
            results[index[item["seed"]]] = result
            bar.update("done")

        tag = re.sub(r"[^a-z0-9]+", "-", label.lower()).strip("-")
        keys = [f"botlab-{tag}-{time.time_ns()}-{i}" for i in range(len(items))]
        if client is not None:
            run_tasks(client, function, items, keys, collect, common)
        else:
            with dask_client(scheduler, workers) as own:
                run_tasks(own, function, items, keys, collect, common)
    bar.close()
    return results


class TextProgress:
    """A one-line progress report on stderr: a bar on a terminal, a line per tenth otherwise."""

    def __init__(self, label: str, total: int, done: int = 0, enabled: bool = True):
        self._label, self._total, self._done = label, total, done
        self._enabled = enabled and total > 0
        self._tty = sys.stderr.isatty()
        self._started = time.perf_counter()
        self._last_tenth = -1
        self._counts: dict[str, int] = {}

    def update(self, tag: str) -> None:
        """Counts one finished item, tagged (e.g. "passed", "failed", "error")."""
        self._done += 1
        self._counts[tag] = self._counts.get(tag, 0) + 1
        if not self._enabled:
            return
        tenth = 10 * self._done // self._total
        if not self._tty and tenth == self._last_tenth and self._done < self._total:
            return
        self._last_tenth = tenth
        width = 30
        filled = width * self._done // self._total
        counts = ", ".join(f"{n} {tag}" for tag, n in sorted(self._counts.items()))
        elapsed = time.perf_counter() - self._started
        line = (f"{self._label}: [{'#' * filled}{'.' * (width - filled)}] "
                f"{self._done}/{self._total} ({counts}) {elapsed:.0f} s")
        print(("\r" + line) if self._tty else line, end="" if self._tty else "\n",
              file=sys.stderr, flush=True)

    def close(self) -> None:
        """Ends the bar's line."""
        if self._enabled and self._tty:
            print(file=sys.stderr, flush=True)
