"""Any policy, not only ours: the public protocol, loading by factory and by plugin, the examples' probe
verdicts, and policies that answer wrongly ending in one line and exit 2 with nothing half-written."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import infravla
from infravla.cli import main
from infravla.policy import registry
from infravla.policy.protocol import PolicyError
from infravla.tasks import generators as gen
from infravla.viz.recording import recording_entities

ROOT = Path(__file__).resolve().parents[1]

BAD_POLICIES = textwrap.dedent(
    """
    import time
    import numpy as np
    from infravla import PolicySpec

    class Straight:
        spec = PolicySpec(onboard_size=16, cctv_size=16)

        def __init__(self, answer=None, sleep=0.0, at_step=0):
            self.answer, self.sleep, self.at_step = answer, sleep, at_step

        def reset(self, scenario):
            pass

        def act(self, obs):
            time.sleep(self.sleep)
            wp = np.zeros((8, 4), np.float32)
            wp[:, 0] = 0.3 * np.arange(1, 9)
            wp[:, 2] = 1.0
            if obs.step >= self.at_step and self.answer is not None:
                return self.answer(wp)
            return wp

    def good():
        return Straight()

    good.task = "spatial"

    def wrong_shape():
        return Straight(lambda wp: wp[:3])

    def with_nan():
        return Straight(lambda wp: wp * np.nan, at_step=2)

    def with_inf():
        return Straight(lambda wp: wp + np.inf)

    def text():
        return Straight(lambda wp: wp.astype(str))

    def slow():
        return Straight(sleep=0.3)

    def raises():
        raise RuntimeError("no weights here")

    def not_a_policy():
        return object()

    def huge_images():
        s = Straight()
        s.spec = PolicySpec(cctv_size=100000)
        return s

    def short_horizon():
        s = Straight()
        s.spec = PolicySpec(horizon=3)
        return s
    """
)


@pytest.fixture
def policies(tmp_path, monkeypatch):
    (tmp_path / "userpolicies.py").write_text(BAD_POLICIES)
    monkeypatch.syspath_prepend(str(tmp_path))
    sc = tmp_path / "scenarios"
    sc.mkdir()
    (sc / "one.json").write_text(gen.spatial_testset()[0].to_json())
    yield tmp_path
    sys.modules.pop("userpolicies", None)


def run(capsys, *args):
    capsys.readouterr()
    code = main([str(a) for a in args])
    return code, capsys.readouterr()


def test_the_protocol_is_public_and_a_plain_class_follows_it(policies):
    d = registry.load("userpolicies:good")
    assert isinstance(d.policy, infravla.Policy) and d.task == "spatial"
    assert registry.factory_arguments("look=False, k=3, name=small, xs=[1, 2]", "p") == {
        "look": False,
        "k": 3,
        "name": "small",
        "xs": [1, 2],
    }


def test_a_factory_policy_runs_in_eval_and_rollout(capsys, policies):
    out = policies / "report.json"
    code, io = run(
        capsys, "eval", "--checkpoint", "userpolicies:good", "--scenarios", policies / "scenarios",
        "--max-steps", "5", "--out", out, "--quiet", "--json",
    )  # fmt: skip
    assert code == 0, io.err
    assert json.loads(io.out)["rollouts"] == 1 and json.loads(out.read_text())["records"][0]["steps"] == 5
    rrd = policies / "r.rrd"
    code, io = run(
        capsys, "rollout", "--checkpoint", "userpolicies:good", "--scenario", policies / "scenarios" / "one.json",
        "--out", rrd, "--max-steps", "3", "--attribution-every", "2", "--quiet",
    )  # fmt: skip
    assert code == 0, io.err
    # a black box's attribution is over its ceiling pixels (occlusion), logged beside the rollout
    assert {"/attribution/pixel_heatmaps", "/attribution/pixel_shares/SE"} <= recording_entities(rrd)


@pytest.mark.parametrize(
    "factory,names",
    [
        ("userpolicies:wrong_shape", ["userpolicies:wrong_shape", "step 0", "shape (3, 4)", "expected (8, 4)"]),
        ("userpolicies:with_nan", ["userpolicies:with_nan", "step 2", "NaN waypoints"]),
        ("userpolicies:with_inf", ["userpolicies:with_inf", "infinite waypoints"]),
        ("userpolicies:text", ["userpolicies:text", "not numbers"]),
        ("userpolicies:raises", ["userpolicies:raises", "the factory raised RuntimeError: no weights here"]),
        ("userpolicies:not_a_policy", ["userpolicies:not_a_policy", "is not a Policy", "spec, reset, act"]),
        ("userpolicies:huge_images", ["userpolicies:huge_images", "spec.cctv_size: 100000"]),
        ("userpolicies:short_horizon", ["userpolicies:short_horizon", "spec.horizon: 3"]),
        ("userpolicies:missing", ["userpolicies:missing", "module userpolicies has no missing"]),
        ("nosuchmodule:make", ["nosuchmodule:make", "cannot import nosuchmodule"]),
        ("userpolicies:good(k=)", ["userpolicies:good(k=)", "cannot read the arguments"]),
    ],
)
def test_a_broken_policy_is_one_line_exit_2_and_no_report(capsys, policies, factory, names):
    out = policies / "report.json"
    args = ["--scenarios", policies / "scenarios", "--max-steps", "4", "--out", out, "--quiet"]
    code, io = run(capsys, "eval", "--checkpoint", factory, *args)
    lines = [line for line in io.err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("infravla: error: "), io.err
    for n in names:
        assert n in lines[0], (n, lines[0])
    assert not out.exists()


def test_a_policy_over_its_step_limit_is_stopped(capsys, policies):
    out = policies / "report.json"
    code, io = run(
        capsys, "eval", "--checkpoint", "userpolicies:slow", "--scenarios", policies / "scenarios",
        "--max-steps", "3", "--step-limit-s", "0.05", "--out", out, "--quiet",
    )  # fmt: skip
    assert code == 2 and "over the limit of 0.05 s" in io.err and "userpolicies:slow" in io.err
    assert not out.exists()
    rrd = policies / "r.rrd"
    code, io = run(
        capsys, "rollout", "--checkpoint", "userpolicies:with_nan", "--scenario",
        policies / "scenarios" / "one.json", "--out", rrd, "--max-steps", "5", "--quiet",
    )  # fmt: skip
    assert code == 2 and "NaN waypoints" in io.err
    assert sorted(p.name for p in policies.iterdir() if p.name != "__pycache__") == ["scenarios", "userpolicies.py"]


def test_a_plugin_is_listed_and_loads_by_its_name(capsys, policies, monkeypatch):
    """A package's entry point in the group infravla.policies (here a distribution's metadata on sys.path,
    as pip would install it)."""
    dist = policies / "userpolicies_dist-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: userpolicies-dist\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[infravla.policies]\nstraight-ahead = userpolicies:good\n")
    assert registry.plugin_names()["straight-ahead"] == "userpolicies:good"
    code, io = run(capsys, "checkpoints", "--json")
    assert (
        code == 0
        and {"name": "straight-ahead", "kind": "plugin"}.items()
        <= next(r for r in json.loads(io.out) if r["name"] == "straight-ahead").items()
    )
    d = registry.load("straight-ahead")
    assert d.name == "straight-ahead" and d.policy.spec.cctv_size == 16


def test_the_shipped_checkpoint_is_one_implementation(policies):
    from infravla.policy.agent import InfraVLAAgent

    d = registry.load("spatial-stage1")
    assert isinstance(d.policy, InfraVLAAgent) and isinstance(d.policy, infravla.Policy)
    assert d.policy.spec.reads_cctv and d.policy.spec.cctv_size == 128 and d.task == "spatial"
    with pytest.raises(PolicyError, match="cannot import"):
        registry.load("no_such_pkg.sub:make")


def _cli(*args, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, cwd=cwd)


def test_the_examples_get_the_verdicts_they_deserve(tmp_path):
    """examples/rule_based.py reads the blockers off the ceiling views and passes the probes; the same
    rules with the views ignored (a copycat) are flagged. examples/tiny_cnn.py, trained from scratch by its
    own script: the shipped weights read the cameras, and the script's --blind training (black ceiling
    views) is flagged. On a tiny probe set, one closed-loop pair for the camera readers; the training
    script on a tiny budget."""
    data = tmp_path / "probe"
    r = _cli("-m", "infravla.cli", "datagen", "--task", "spatial", "--scenes", "4", "--seed", "3", "--workers", "1",
             "--out", data, "--quiet")  # fmt: skip
    assert r.returncode == 0, r.stderr
    blind = tmp_path / "blind.safetensors"
    r = _cli("examples/train_tiny_cnn.py", data, "--blind", "--steps", "40", "--out", blind)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["blind"] is True and blind.is_file()
    verdicts = {}
    refs = (
        ("examples.rule_based:make", "1"),
        ("examples.rule_based:make(look=False)", "0"),
        ("examples.tiny_cnn:make", "1"),
        (f"examples.tiny_cnn:make(weights='{blind}')", "0"),
    )
    # the four probes at once, one torch thread each: they are independent, and mostly start-up and
    # simulation on one core
    probe = [
        sys.executable,
        "-m",
        "infravla.cli",
        "probe",
        "--task",
        "spatial",
        "--data",
        str(data),
        "--quiet",
        "--json",
    ]
    one_thread = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(
            [*probe, "--checkpoint", ref, "--closed-loop", loop],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=one_thread,
        )
        for ref, loop in refs
    ]
    for (ref, _), proc in zip(refs, procs):
        out, err = proc.communicate(timeout=900)
        assert proc.returncode in (0, 1), err
        verdicts[ref.split("(")[0] + ("(blind)" if "look=False" in ref or "blind" in ref else "")] = (
            proc.returncode,
            json.loads(out)["verdict"],
        )
    assert verdicts == {
        "examples.rule_based:make": (0, "uses_cameras"),
        "examples.rule_based:make(blind)": (1, "shortcut"),
        "examples.tiny_cnn:make": (0, "uses_cameras"),
        "examples.tiny_cnn:make(blind)": (1, "shortcut"),
    }
    # the training script's own bad input: one line, exit 2, nothing written
    r = _cli("examples/train_tiny_cnn.py", tmp_path / "nowhere", "--out", tmp_path / "w.safetensors")
    assert r.returncode == 2 and "not an infravla datagen folder" in r.stderr and r.stderr.count("\n") == 1
    r = _cli("examples/train_tiny_cnn.py", data, "--out", tmp_path / "w.bin")
    assert r.returncode == 2 and ".safetensors" in r.stderr
    assert not (tmp_path / "w.safetensors").exists()


def test_waypoints_of_the_rule_based_example_follow_the_protocol():
    sys.path.insert(0, str(ROOT))
    try:
        from examples.rule_based import make
    finally:
        sys.path.remove(str(ROOT))
    from infravla.sim.env import WarehouseEnv, to_observation

    env = WarehouseEnv("spatial")
    sc = gen.spatial_testset()[0]
    obs, _ = env.reset(options={"scenario": sc})
    p = make()
    p.reset(sc)
    wp = p.act(to_observation(obs, 0, sc, env.config))
    env.close()
    assert wp.shape == (8, 4) and np.isfinite(wp).all() and wp[4, 0] > 0  # ahead of the robot
    assert sorted(p.see_blocked(to_observation(obs, 0, sc, env.config))) == sorted(b.aisle for b in sc.blockers)


class _Bright:
    """Steers by how bright one ceiling patch is: view 1 (NE), the patch at rows and columns 32-47. A
    differentiable version (act_torch) and a black box (act only) of the same function."""

    def __init__(self, differentiable: bool):
        self.spec = infravla.PolicySpec(onboard_size=16, cctv_size=64, differentiable=differentiable)
        if differentiable:
            self.act_torch = self._act_torch

    def reset(self, scenario):
        pass

    def _act_torch(self, obs, cctv):
        import torch

        wp = torch.zeros(8, 4)
        wp[:, 0] = 0.3 * torch.arange(1, 9)
        wp[:, 2] = 1.0
        return wp + torch.zeros(8, 4).index_fill(1, torch.tensor([1]), 1.0) * cctv[1, 32:48, 32:48].mean() / 255

    def act(self, obs):
        import torch

        return self._act_torch(obs, torch.as_tensor(obs.cctv_images(), dtype=torch.float32)).numpy()


@pytest.mark.parametrize("differentiable,method", [(True, "integrated_gradients"), (False, "occlusion")])
def test_pixel_attribution_finds_the_patch_a_policy_reads(differentiable, method):
    from infravla.plotting import figure_rgb
    from infravla.probes.pixels import pixel_attribution, pixel_figure
    from infravla.sim.env import camera_views

    images = np.full((4, 64, 64, 3), 60, np.uint8)
    images[1, 32:48, 32:48] = 250
    obs = infravla.Observation(np.zeros((16, 16, 3), np.uint8), camera_views(images), (0.0, 0.0, 0.0), None, "x", 0)
    pa = pixel_attribution(_Bright(differentiable), obs)
    assert pa.method == method and pa.top_view() == "NE" and pa.view_shares["NE"] > 0.99
    ne = pa.patch_maps["NE"]
    assert ne.shape == (4, 4) and np.unravel_index(ne.argmax(), ne.shape) == (2, 2)
    assert pa.output_change == pytest.approx((250 - (0 if differentiable else 128)) / 255, rel=1e-3)
    # drawn in the token maps' unit: a view's patches sum to its share
    assert pa.share_maps()["NE"].sum() == pytest.approx(pa.view_shares["NE"])
    picture = figure_rgb(pixel_figure(images, pa, pose=(0.0, 0.0, 0.0)))
    assert picture.ndim == 3 and picture.shape[2] == 3 and picture.std() > 0


def test_an_exported_onnx_file_is_a_policy_within_1e4_of_torch(capsys, tmp_path):
    """infravla export writes the checkpoint as ONNX with its spec; the file is a policy wherever one is
    taken, and its waypoints match torch's within 1e-4 on recorded probe frames."""
    from infravla.eval.rollout import policy_command
    from infravla.policy.agent import InfraVLAAgent
    from infravla.policy.onnx import OnnxPolicy
    from infravla.sim.env import WarehouseEnv, to_observation

    path = tmp_path / "spatial-stage1.onnx"
    code, io = run(capsys, "export", "--checkpoint", "spatial-stage1", "--onnx", path, "--json")
    assert code == 0, io.err
    assert json.loads(io.out)["task"] == "spatial"
    d = registry.load(str(path))
    assert isinstance(d.policy, OnnxPolicy) and d.task == "spatial" and d.policy.spec.reads_cctv
    torch_agent = registry.load("spatial-stage1").policy
    assert isinstance(torch_agent, InfraVLAAgent)
    env = WarehouseEnv("spatial")
    for sc in gen.spatial_testset()[:3]:
        obs, _ = env.reset(options={"scenario": sc})
        o = to_observation(obs, 0, sc, env.config)
        assert np.abs(d.policy.act(o) - torch_agent.act_batch([o])[0]).max() < 1e-4
    env.close()
    code, io = run(capsys, "export", "--checkpoint", "spatial-stage1", "--onnx", tmp_path / "x.bin")
    assert code == 2 and "must end in .onnx" in io.err
    # a checkpoint that grounds typed instructions to its vocabulary exports too (the vocabulary's
    # embeddings become constants), and grounds a paraphrase as torch does
    path = tmp_path / "semantic-stage2.onnx"
    code, io = run(capsys, "export", "--checkpoint", "semantic-stage2", "--onnx", path)
    assert code == 0, io.err
    onnx_policy, torch_agent = registry.load(str(path)).policy, registry.load("semantic-stage2").policy
    env = WarehouseEnv("semantic")
    sc = dataclasses.replace(gen.semantic_testset()[0], instruction="could you go to the box please")
    obs, _ = env.reset(options={"scenario": sc})
    o = to_observation(obs, 0, sc, env.config)
    assert np.abs(onnx_policy.act(o) - torch_agent.act_batch([o])[0]).max() < 1e-4
    env.close()
    # the fast layout (the CCTV branch's own patch stem, instruction readers): along a rollout torch's
    # incremental closed-loop path and the exported full forward pass agree as well
    path = tmp_path / "semantic-stage1-fast.onnx"
    code, io = run(capsys, "export", "--checkpoint", "semantic-stage1-fast", "--onnx", path)
    assert code == 0, io.err
    onnx_policy, torch_agent = registry.load(str(path)).policy, registry.load("semantic-stage1-fast").policy
    env = WarehouseEnv("semantic")
    sc = gen.semantic_testset()[1]
    obs, _ = env.reset(options={"scenario": sc})
    torch_agent.reset(sc)
    for t in range(12):
        o = to_observation(obs, t, sc, env.config)
        a = torch_agent.act(o)
        assert np.abs(onnx_policy.act(o) - a).max() < 1e-4, t
        obs, *_ = env.step(list(policy_command(a)))
    env.close()
    (tmp_path / "bad.onnx").write_bytes(b"not onnx")
    code, io = run(capsys, "eval", "--checkpoint", tmp_path / "bad.onnx", "--task", "spatial", "--quiet")
    assert code == 2 and "onnxruntime cannot load it" in io.err


def test_bench_measures_any_policy(capsys, policies):
    code, io = run(capsys, "bench", "policy", "--checkpoint", "userpolicies:good", "--json")
    assert code == 0, io.err
    r = json.loads(io.out)
    assert r["policy"] == "userpolicies:good" and r["task"] == "spatial" and r["reads_cctv"]
    assert 0 < r["step_ms"] < r["decision_step_ms"] and r["realtime_factor"] > 0
    code, io = run(capsys, "bench", "sim", "--checkpoint", "userpolicies:good")
    assert code == 2 and "measures no policy" in io.err and io.err.count("\n") == 1
    code, io = run(capsys, "bench", "policy", "--checkpoint", "userpolicies:missing")
    assert code == 2 and "module userpolicies has no missing" in io.err
