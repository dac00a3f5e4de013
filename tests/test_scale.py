"""Ray (``--ray``) on a real two-node cluster on this machine: the same dataset content hash and the same
evaluation records as one machine, tasks on both nodes, a worker killed and a node removed mid-run
without changing a byte, and no Ray process listening or connecting anywhere but 127.0.0.1."""

import ipaddress
import os
import signal
import threading
import time

import pytest

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # before Ray is imported: loopback only
import psutil  # noqa: E402
import ray  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402

from infravla.cli import main  # noqa: E402
from infravla.data.datagen import DatagenConfig, generate  # noqa: E402
from infravla.data.store import Dataset  # noqa: E402
from infravla.eval.evaluate import evaluate  # noqa: E402
from infravla.policy import registry  # noqa: E402
from infravla.sim.config import SimConfig  # noqa: E402
from infravla.tasks import generators as gen  # noqa: E402

NODE = {"num_cpus": 1, "node_ip_address": "127.0.0.1", "object_store_memory": 100 * 2**20}


@pytest.fixture(scope="module")
def cluster():
    c = Cluster(initialize_head=True, head_node_args={**NODE, "include_dashboard": False})
    c.add_node(**NODE)
    ray.init(address=c.address, _node_ip_address="127.0.0.1", log_to_driver=False, logging_level="ERROR")
    yield c
    ray.shutdown()
    c.shutdown()


def _hash(root) -> str:
    return Dataset(root).content_hash()


@pytest.fixture(scope="module")
def local_hash(tmp_path_factory):
    root = tmp_path_factory.mktemp("local") / "data"
    generate(DatagenConfig("spatial", 4, seed=11), root, workers=1, progress=False)
    return _hash(root)


def _ray_processes() -> list[psutil.Process]:
    me = psutil.Process()
    return [p for p in me.children(recursive=True)]


def test_ray_stays_on_the_loopback_address(cluster):
    ray.get([ray.remote(num_cpus=1)(lambda: 0).remote() for _ in range(2)])
    seen, bad = 0, []
    for p in _ray_processes():
        try:
            conns = p.net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        for c in conns:
            for addr in (c.laddr, c.raddr):
                if not addr:
                    continue
                ip = ipaddress.ip_address(addr.ip)
                ip = getattr(ip, "ipv4_mapped", None) or ip
                seen += 1
                if not ip.is_loopback:
                    bad.append((p.name(), c.status, addr.ip, addr.port))
    assert seen > 0 and not bad, bad


def test_datagen_on_two_nodes_has_the_local_content_hash(cluster, local_hash, tmp_path):
    s = generate(DatagenConfig("spatial", 4, seed=11), tmp_path / "data", progress=False, ray="local")
    assert s["ray_nodes"] == 2 and s["generated_scenes"] == 4  # the tasks landed on both nodes
    assert _hash(tmp_path / "data") == local_hash
    assert not (tmp_path / "data" / ".partial").exists()


def _run_and_interrupt(root, interrupt) -> dict:
    """Generate on Ray in a thread; call ``interrupt()`` once the first task runs; the summary."""
    out = {}
    t = threading.Thread(
        target=lambda: out.update(generate(DatagenConfig("spatial", 4, seed=11), root, progress=False, ray="local"))
    )
    t.start()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not _running("scene_on_ray"):
        time.sleep(0.05)
    interrupt()
    t.join(300)
    assert not t.is_alive()
    return out


def _running(task: str) -> list[psutil.Process]:
    found = []
    for p in _ray_processes():
        try:
            if task in " ".join(p.cmdline()):
                found.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return found


def test_a_worker_killed_mid_task_is_retried_and_changes_nothing(cluster, local_hash, tmp_path):
    killed = []

    def kill():
        for p in _running("scene_on_ray")[:1]:
            p.send_signal(signal.SIGKILL)
            killed.append(p.pid)

    s = _run_and_interrupt(tmp_path / "data", kill)
    assert killed and s["generated_scenes"] == 4
    assert _hash(tmp_path / "data") == local_hash


def test_a_node_removed_mid_run_loses_nothing(cluster, local_hash, tmp_path):
    extra = cluster.add_node(**NODE)
    cluster.wait_for_nodes()
    s = _run_and_interrupt(tmp_path / "data", lambda: cluster.remove_node(extra, allow_graceful=False))
    assert s["generated_scenes"] == 4
    assert _hash(tmp_path / "data") == local_hash


def test_evaluation_on_ray_has_the_records_of_independent_rollouts(cluster):
    scenarios = gen.spatial_testset()[:4]
    policy = registry.load("spatial-stage1")
    sim = SimConfig.for_policy(policy.policy.spec)
    kw = {"max_steps": 12, "repeats": 2, "progress": False}
    here = evaluate(policy, scenarios, sim, independent=True, **kw)
    there = evaluate(policy, scenarios, sim, ray="local", **kw)
    assert [r.to_dict() for r in there] == [r.to_dict() for r in here]
    assert [r.extra["repeat"] for r in there] == [0] * 4 + [1] * 4


def test_closed_loop_swaps_on_ray_are_independent_rollouts(cluster, tmp_path):
    from infravla.eval.evaluate import fresh
    from infravla.probes.counterfactual import closed_loop_swap, counterfactual_of

    policy = registry.load("spatial-stage1")
    pairs = [(sc, counterfactual_of(sc)) for sc in gen.spatial_testset()[:2]]
    there = closed_loop_swap(policy, pairs, max_steps=15, ray="local")
    here = [closed_loop_swap(fresh(policy), [p], max_steps=15)["rollouts"][0] for p in pairs]
    assert there["rollouts"] == here and there["decided"] == sum(r["follows"] != "neither" for r in here)


def test_ray_options_on_the_command_line(cluster, tmp_path, capsys):
    # --ray alone means a Ray here (the test's cluster is the one connected)
    code = main(["datagen", "--task", "semantic", "--scenes", "2", "--out", str(tmp_path / "d"), "--quiet", "--ray"])
    assert code == 0 and len(Dataset(tmp_path / "d").trajectories) > 0
    capsys.readouterr()
    # an address nothing answers at is one line before any work (Ray itself would retry for minutes)
    code = main(["eval", "--checkpoint", "spatial-stage1", "--ray", "127.0.0.1:1", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "--ray 127.0.0.1:1: cannot connect to a Ray cluster there" in err and err.count("\n") == 1
