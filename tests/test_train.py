"""A tiny end-to-end run of the real entry points: datagen -> base -> InfraVLA with LoRA -> eval."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from infravla.data.datagen import DatagenConfig, generate
from infravla.policy.checkpoint import CheckpointError, load_policy
from infravla.sim.config import SimConfig
from infravla.train.finetune import TrainConfig, sampling_weights, train

SIM = SimConfig(cctv_size=32, onboard_size=16)  # 4 CCTV tokens per view after 2x2 pooling
POLICY = {"d_model": 32, "n_layers": 2, "n_heads": 2, "vision": {"width": 16, "text_dim": 384},
          "onboard_size": 16, "cctv_size": 32, "cctv_tokens_per_view": 4}


def cli(*args):
    return subprocess.run([sys.executable, "-m", "infravla.cli", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("d") / "sem"
    generate(DatagenConfig("semantic", 7, seed=3, sim=SIM), out, progress=False)  # 6 train + 1 val scene
    return out


def test_upsampling_weights_give_the_table_one_share():
    snip = np.zeros(1000, bool)
    snip[:60] = True
    w = sampling_weights(snip, 0.5)
    assert w[snip].sum() == pytest.approx(0.5)
    assert sampling_weights(snip, None)[snip].sum() == pytest.approx(0.06)


def test_base_then_infravla_then_eval(tmp_path, data):
    base = train(TrainConfig(data=str(data), steps=6, batch=4, lr=1e-3, use_cctv=False, lora=False, policy=POLICY,
                             val_every=3, save_every=100, vision_init=None), tmp_path / "base", progress=False)
    assert not base["use_cctv"]
    cfg = json.dumps({"data": str(data), "steps": 6, "batch": 4, "lr": 1e-3, "init": str(tmp_path / "base" / "policy"),
                      "use_cctv": True, "lora": True, "val_every": 3, "save_every": 3})
    (tmp_path / "stage1.json").write_text(cfg)
    r = cli("train", "--config", str(tmp_path / "stage1.json"), "--out", str(tmp_path / "s1"), "--quiet", "--json")
    assert r.returncode == 0, r.stderr
    model, meta = load_policy(tmp_path / "s1" / "policy")
    assert model.cfg.use_cctv and meta["task"] == "semantic"
    curve = json.loads((tmp_path / "s1" / "curve.json").read_text())
    assert "val_snippet_loss" in curve[-1] and (tmp_path / "s1" / "curve.png").exists()
    # Resume: a second run from the state saved at step 3 ends with the same weights.
    resumed = tmp_path / "s1b"
    resumed.mkdir()
    for f in ("resume.safetensors", "resume.json"):
        (resumed / f).write_bytes((tmp_path / "s1" / f).read_bytes())
    assert json.loads((resumed / "resume.json").read_text())["step"] == 3
    r = cli("train", "--config", str(tmp_path / "stage1.json"), "--out", str(resumed), "--quiet")
    assert r.returncode == 0, r.stderr
    m2, _ = load_policy(resumed / "policy")
    for (k, a), (_, b) in zip(model.state_dict().items(), m2.state_dict().items()):
        assert torch.allclose(a, b, atol=1e-6), k
    # Closed loop on two test scenarios, records saved.
    r = cli("eval", "--checkpoint", str(tmp_path / "s1" / "policy"), "--scenarios", str(_two_scenarios(tmp_path)),
            "--json", str(tmp_path / "eval.json"), "--max-steps", "4", "--quiet")
    assert r.returncode == 0, r.stderr
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert ev["rollouts"] == 2 and len(ev["records"]) == 2 and "sr" in ev and "clearance_m" in ev
    assert np.array(ev["records"][0]["predictions"]).shape[1:] == (8, 4)


def _two_scenarios(tmp_path):
    from infravla.tasks import generators as gen

    d = tmp_path / "scen"
    d.mkdir()
    for sc in gen.testset("semantic", "test")[:2]:
        (d / f"{sc.name}.json").write_text(sc.to_json())
    return d


def test_bad_checkpoints_get_clear_messages(tmp_path, data):
    train(TrainConfig(data=str(data), steps=1, batch=2, use_cctv=False, lora=False, policy=POLICY, vision_init=None),
          tmp_path / "b", progress=False)
    ck = tmp_path / "b" / "policy"
    doc = json.loads((ck / "config.json").read_text())
    doc["policy"]["use_cctv"] = True  # config no longer matches the weights
    (ck / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="do not match config.json"):
        load_policy(ck)
    (ck / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_policy(ck)
    r = cli("eval", "--checkpoint", "no-such-checkpoint", "--task", "semantic")
    assert r.returncode == 2 and "no checkpoint 'no-such-checkpoint'" in r.stderr


def test_fresh_policy_starts_from_the_aligned_encoder():
    from infravla.policy.vision import SHIPPED_VISION
    from infravla.train.binding import load_vision
    from infravla.train.finetune import build_policy

    model = build_policy(TrainConfig(lora=False, use_cctv=True))
    enc, head = load_vision(SHIPPED_VISION)
    for k, v in enc.state_dict().items():
        assert torch.equal(model.onboard.encoder.state_dict()[k], v)
        assert torch.equal(model.cctv.encoder.state_dict()[k], v)  # the CCTV branch copies the on-board one
    assert torch.equal(model.cctv.align.proj.weight, head.proj.weight)
