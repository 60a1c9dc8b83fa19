"""Who can reach a run: every socket botlab listens on is on the loopback interface.

A real ``botlab campaign`` (a Dask LocalCluster: scheduler, worker, nanny, dashboard) and a
real ``botlab balance --view`` (Meshcat) run in a subprocess while the test lists the listening
sockets of the process and its children, as ``ss -ltnp`` would.
"""

import ipaddress
import subprocess
import sys
import time

import psutil
import pytest

from botlab.diagrams.dask_pool import ClusterOptions, dask_client


def listening(process: psutil.Process) -> set[tuple[str, int]]:
    """(address, port) of every socket the process and its children listen on."""
    found = set()
    try:
        family = [process, *process.children(recursive=True)]
    except psutil.NoSuchProcess:
        return found
    for member in family:
        try:
            connections = member.net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        found |= {(c.laddr.ip, c.laddr.port) for c in connections
                  if c.status == psutil.CONN_LISTEN}
    return found


def loopback(address: str) -> bool:
    return ipaddress.ip_address(address).is_loopback


def sockets_during(argv: list[str], enough: int, timeout_sec: float = 120.0) -> set:
    """Runs ``botlab ARGV`` and collects its listening sockets until it ends."""
    command = [sys.executable, "-m", "botlab.diagrams.cli", *argv]
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True)
    process = psutil.Process(child.pid)
    seen: set = set()
    started = time.monotonic()
    try:
        while child.poll() is None and time.monotonic() - started < timeout_sec:
            seen |= listening(process)
            time.sleep(0.05)
    finally:
        if child.poll() is None:
            child.kill()
        _, err = child.communicate()
    assert child.returncode == 0, err
    assert len(seen) >= enough, f"saw only {seen}"
    return seen


def test_a_campaign_listens_on_loopback_only(tmp_path):
    vary = tmp_path / "vary.yaml"
    vary.write_text("replace_defaults: true\nduration_sec: 0.5\ntilt_deg: 2.0\n")
    seen = sockets_during(["campaign", "--runs", "2", "--workers", "1", "--vary", str(vary),
                           "--out", str(tmp_path / "out"), "--json"], enough=3)
    print(f"\ncampaign listened on {sorted(seen)}")
    # The scheduler, the dashboard, the worker and its nanny: none on 0.0.0.0.
    assert all(loopback(address) for address, _ in seen), seen


def test_a_live_view_listens_on_loopback_only(tmp_path):
    seen = sockets_during(["balance", "--view", "--duration", "1.5", "--no-replay",
                           "--out", str(tmp_path)], enough=1)
    print(f"\nbalance --view listened on {sorted(seen)}")
    assert all(loopback(address) for address, _ in seen), seen


@pytest.mark.parametrize("asked, wide", [("127.0.0.1:0", False), ("0.0.0.0:0", True)])
def test_the_dashboard_listens_where_it_is_asked_to(asked, wide):
    me = psutil.Process()
    before = listening(me)
    with dask_client(cluster=ClusterOptions(workers=1, dashboard_address=asked)) as client:
        opened = listening(me) - before
        services = client.scheduler_info()["services"]
    print(f"\n--dashboard-address {asked}: {sorted(opened)}, services {services}")
    assert any(not loopback(address) for address, _ in opened) == wide
    dashboard = [port for address, port in opened if port == services["dashboard"]]
    assert len(dashboard) == 1
