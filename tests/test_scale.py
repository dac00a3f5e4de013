"""Ray (``--ray``) on a real two-node cluster on this machine: the same dataset content hash and the same
evaluation records as one machine, tasks on both nodes, a worker killed and a node removed mid-run
without changing a byte, and no Ray process listening or connecting anywhere but 127.0.0.1."""

import ipaddress
import json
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


TINY_RECIPE = {
    "about": "the shipped spatial recipe's steps on a tiny budget",
    "steps": [
        {"name": "data", "per_seed": False, "args": ["datagen", "--task", "spatial", "--scenes", "2", "--seed", "0",
                                                     "--workers", "1", "--out", "{out}/data", "--quiet"]},
        {"name": "stage1", "args": ["train", "--config", "spatial-stage1", "--data", "{out}/data", "--seed", "{seed}",
                                    "--steps", "3", "--batch", "4", "--out", "{out}/stage1-seed{seed}", "--quiet"]},
        {"name": "recovery", "args": ["mine-recovery", "--checkpoint", "{out}/stage1-seed{seed}/policy", "--data",
                                      "{out}/data", "--out", "{out}/recovery-seed{seed}", "--k", "1", "--seed",
                                      "{seed}", "--quiet"]},
        {"name": "stage2", "args": ["train", "--config", "spatial-stage2", "--data", "{out}/data", "--seed", "{seed}",
                                    "--init", "{out}/stage1-seed{seed}/policy", "--recovery", "{out}/recovery-seed{seed}",
                                    "--steps", "3", "--batch", "4", "--out", "{out}/stage2-seed{seed}", "--quiet"]},
        {"name": "eval", "result": True, "args": ["eval", "--checkpoint", "{out}/stage2-seed{seed}/policy", "--split",
                                                  "test", "--max-steps", "2", "--out", "{out}/eval-seed{seed}.json",
                                                  "--quiet"]},
        {"name": "probe", "result": True, "exit_ok": [0, 1],
         "args": ["probe", "--checkpoint", "{out}/stage2-seed{seed}/policy", "--task", "spatial", "--data",
                  "{out}/data", "--closed-loop", "0", "--out", "{out}/probe-seed{seed}.json", "--quiet"]},
    ],
}  # fmt: skip


def _figures(results: dict, tag: str) -> dict:
    return {k: v for k, v in results[tag].items() if k not in ("checkpoint", "data", "seconds")}


@pytest.fixture(scope="module")
def swept(cluster, tmp_path_factory):
    from infravla.sweep import Recipe, sweep

    out = tmp_path_factory.mktemp("sweep")
    return out, sweep(Recipe.from_dict(TINY_RECIPE), [0, 1], out, main, ray="local", progress=False)


def test_a_sweep_runs_each_seed_and_gathers_the_results(swept):
    from infravla.sweep import Recipe, sweep

    out, results = swept
    assert sorted(results) == ["eval_seed0", "eval_seed1", "probe_seed0", "probe_seed1"]
    assert results["eval_seed0"]["rollouts"] == 72 and results["probe_seed1"]["verdict"] in ("shortcut", "uses_cameras")
    assert json.loads((out / "results.json").read_text()) == results
    assert (out / ".sweep" / "data.done").is_file() and (out / ".sweep" / "stage2_seed1.done").is_file()
    # the seeds trained differently, and a rerun finds every step done and changes nothing
    assert (out / "stage1-seed0" / "policy").is_dir() and (out / "stage1-seed1" / "policy").is_dir()
    stamp = (out / "stage2-seed0" / "policy" / "model.safetensors").stat().st_mtime_ns
    assert sweep(Recipe.from_dict(TINY_RECIPE), [0, 1], out, main, ray="local", progress=False) == results
    assert (out / "stage2-seed0" / "policy" / "model.safetensors").stat().st_mtime_ns == stamp


def test_a_bad_recipe_is_one_line_before_any_work(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    for doc, said in (
        ({"steps": []}, "a non-empty list of steps"),
        ({"steps": [{"name": "a", "args": ["eval", "{nope}"]}]}, "unknown placeholder 'nope'"),
        ({"steps": [{"name": "a", "args": ["datagen"], "per_seed": False, "cpus": 0}]}, "cpus: must be an integer"),
        ({"steps": [{"name": "a", "args": ["x"]}, {"name": "a", "args": ["y"]}]}, "used twice"),
    ):
        bad.write_text(json.dumps(doc))
        code = main(["sweep", str(bad), "--out", str(tmp_path / "o"), "--quiet"])
        err = capsys.readouterr().err
        assert code == 2 and said in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_killed_sweep_driver_resumes_to_the_same_results(swept, tmp_path):
    """The driver (infravla sweep, its own Ray) killed once its first steps are done, then rerun with the
    same command: it ends with seed 0's results of the uninterrupted sweep."""
    import subprocess
    import sys

    _, uninterrupted = swept
    recipe, out = tmp_path / "tiny.json", tmp_path / "out"
    recipe.write_text(json.dumps(TINY_RECIPE))
    cmd = [sys.executable, "-m", "infravla.cli", "sweep", str(recipe), "--seeds", "0", "--out", str(out), "--quiet"]
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (out / ".sweep" / "stage1_seed0.done").exists():
        time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)  # the driver and the Ray it started
    p.wait()
    assert not (out / "results.json").exists()
    r = subprocess.run(cmd + ["--json"], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    again = json.loads((out / "results.json").read_text())
    for tag in ("eval_seed0", "probe_seed0"):
        assert _figures(again, tag) == _figures(uninterrupted, tag)


def test_recovery_mined_on_ray_is_the_set_mined_here(cluster, tmp_path):
    """mine-recovery --ray (rng per-snippet): every candidate its own generator and a fresh policy, so the
    Ray tasks mine the recovery set the local loop does, byte for byte, and the same trajectories."""
    from infravla.data.recovery import RecoveryConfig, mine

    data = tmp_path / "data"
    generate(DatagenConfig("spatial", 2, seed=11), data, workers=1, progress=False)
    policy = registry.load("spatial-stage1")
    cfg = RecoveryConfig(k=2, seed=0, rng="per-snippet", max_extra_steps=4)  # short rollouts: a small test
    here = mine(policy, data, tmp_path / "here", cfg, progress=False)
    there = mine(policy, data, tmp_path / "there", cfg, progress=False, ray="local")
    assert here == {**there, "out": here["out"]} and here["mined"] == 2
    assert _hash(tmp_path / "here") == _hash(tmp_path / "there")
    meta = [json.loads((tmp_path / d / "dataset.json").read_text())["trajectories"] for d in ("here", "there")]
    assert meta[0] == meta[1]
    with pytest.raises(ValueError, match="per-snippet"):
        mine(policy, data, tmp_path / "x", RecoveryConfig(k=1), progress=False, ray="local")
    code = main(["mine-recovery", "--checkpoint", "spatial-stage1", "--data", str(data), "--out", str(tmp_path / "y"),
                 "--ray", "--quiet"])  # fmt: skip
    assert code == 2 and not (tmp_path / "y").exists()
