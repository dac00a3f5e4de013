"""A tiny end-to-end run of the real entry points: datagen -> base -> InfraVLA with LoRA -> eval."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from infravla.data.datagen import DatagenConfig, generate
from infravla.policy.checkpoint import CheckpointError, load_policy
from infravla.policy.inputs import instruction_features
from infravla.sim.config import SimConfig
from infravla.train.finetune import (
    TrainConfig,
    learning_rate,
    noisy_instructions,
    sampling_weights,
    train,
    validation_loss,
)

SIM = SimConfig(cctv_size=32, onboard_size=16)  # 4 CCTV tokens per view after 2x2 pooling
POLICY = {
    "d_model": 32,
    "n_layers": 2,
    "n_heads": 2,
    "vision": {"width": 16, "text_dim": 384},
    "onboard_size": 16,
    "cctv_size": 32,
    "cctv_tokens_per_view": 4,
}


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


def test_cosine_schedule_warms_up_then_decays_to_zero():
    cfg = TrainConfig(steps=110, lr=1e-3, schedule="cosine", warmup=10)
    rates = [learning_rate(cfg, s) for s in range(110)]
    assert rates[0] == pytest.approx(1e-4) and rates[9] == pytest.approx(1e-3)
    assert rates[60] == pytest.approx(5e-4) and rates[-1] < 1e-6
    assert all(a >= b for a, b in zip(rates[9:], rates[10:]))
    assert learning_rate(TrainConfig(lr=3e-4), 500) == 3e-4
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="linear")
    with pytest.raises(ValueError, match="warmup"):
        TrainConfig(steps=10, warmup=10)


def test_instruction_noise_keeps_unit_norm_and_leaves_pose_goals_alone():
    lang = torch.nn.functional.normalize(torch.randn(6, 384), dim=1)
    lang[2] = 0.0  # a frame with a pose goal has no instruction
    a = noisy_instructions(lang, 0.05, np.random.default_rng([0, 7]))
    b = noisy_instructions(lang, 0.05, np.random.default_rng([0, 7]))
    assert torch.equal(a, b) and torch.equal(a[2], lang[2])
    keep = [0, 1, 3, 4, 5]
    torch.testing.assert_close(a[keep].norm(dim=1), torch.ones(5))
    cos = (a[keep] * lang[keep]).sum(1)
    assert ((cos > 0.55) & (cos < 0.85)).all()  # 0.05 per dimension over 384: cosine about 0.71
    with pytest.raises(ValueError, match="instruction_noise"):
        TrainConfig(instruction_noise=-0.1)


def test_training_aliases_are_disjoint_from_the_synonym_test_split():
    from infravla.tasks.generators import SYNONYMS
    from infravla.train.aliases import TRAINING_ALIASES

    test_words = {w for ws in SYNONYMS.values() for w in ws}
    train_words = [w for ws in TRAINING_ALIASES.values() for w in ws]
    assert len(set(train_words)) == len(train_words) and not test_words & set(train_words)
    assert set(TRAINING_ALIASES) == set(SYNONYMS)
    from infravla.tasks.generators import BLIND_SYNONYMS

    blind = [w for ws in BLIND_SYNONYMS.values() for w in ws]
    assert set(BLIND_SYNONYMS) == set(SYNONYMS) and len(set(blind)) == len(blind) == 24
    assert not set(blind) & (test_words | set(train_words))


def _instruction_batch():
    """Four canonical instructions, a pose goal (no instruction) and a custom text, as a batch."""
    from infravla.tasks.scenario import default_instruction

    kinds = ["box", "forklift", "traffic_cone", "barrel", None, "custom"]
    rows = [
        instruction_features(default_instruction(k))
        if k not in (None, "custom")
        else instruction_features("go to the shelf" if k else None)
        for k in kinds
    ]
    return kinds, torch.from_numpy(np.stack(rows))


def test_instruction_aliases_replace_only_canonical_instructions_by_their_own_objects_aliases():
    from infravla.policy import language
    from infravla.train.aliases import TRAINING_ALIASES, AliasTable

    table = AliasTable()
    kinds, lang = _instruction_batch()
    assert table.kind_of(lang).tolist()[4:] == [-1, -1]
    out = table.apply(lang, 1.0, np.random.default_rng(3))
    assert torch.equal(out, table.apply(lang, 1.0, np.random.default_rng(3)))
    assert torch.equal(out[4:], lang[4:])  # pose goal and custom text untouched
    for i, k in enumerate(kinds[:4]):
        words = [f"move toward the {w}" for w in TRAINING_ALIASES[k]]
        assert any(torch.allclose(out[i], torch.from_numpy(language.embed(w))) for w in words), k
    assert torch.equal(table.apply(lang, 0.0, np.random.default_rng(3)), lang)
    with pytest.raises(ValueError, match="instruction_aliases"):
        TrainConfig(instruction_aliases=1.5)


def test_training_phrasings_are_disjoint_from_the_held_out_phrasing_splits():
    from infravla.tasks.phrasings import BLIND_PHRASINGS, TEST_PHRASINGS, normalise
    from infravla.train.aliases import TRAINING_PHRASINGS
    from infravla.train.align import TEMPLATES

    train_forms = [normalise(t) for t in TRAINING_PHRASINGS]
    train_forms += [normalise(t.replace("{}", "{object}")) for t in TEMPLATES]  # stage 0 trains on these too
    assert len(set(train_forms[: len(TRAINING_PHRASINGS)])) == len(TRAINING_PHRASINGS)
    assert len(TEST_PHRASINGS) >= 12 and len(BLIND_PHRASINGS) >= 12
    for held_out in (TEST_PHRASINGS, BLIND_PHRASINGS):
        forms = [normalise(t) for t in held_out]
        assert len(set(forms)) == len(forms)
        assert not set(forms) & set(train_forms), sorted(set(forms) & set(train_forms))
    for t in TRAINING_PHRASINGS + TEST_PHRASINGS + BLIND_PHRASINGS:
        assert t.count("{object}") == 1, t


def test_phrasing_splits_are_the_test_scenes_with_every_phrasing_3_times_per_object():
    from collections import Counter

    from infravla.geometry import OBJECT_NAMES
    from infravla.tasks import generators as gen
    from infravla.tasks.phrasings import PHRASING_SPLITS, phrase

    test = {(tuple(s.objects), s.target) for s in gen.testset("semantic", "test")}
    for split, templates in PHRASING_SPLITS.items():
        scs = gen.testset("semantic", split)
        assert len(scs) == 12 * len(templates) and len({s.name for s in scs}) == len(scs)
        for p, t in enumerate(templates):
            group = scs[12 * p : 12 * (p + 1)]
            assert Counter(s.target for s in group) == {k: 3 for k in OBJECT_NAMES}
            assert all(s.instruction == phrase(t, OBJECT_NAMES[s.target]) for s in group)
            assert all((tuple(s.objects), s.target) in test for s in group)
    assert phrase("GO TO THE {object} NOW", "traffic cone") == "GO TO THE TRAFFIC CONE NOW"


def test_instruction_phrasings_replace_canonical_instructions_by_a_training_phrasing_of_the_same_object():
    from infravla.policy import language
    from infravla.train.aliases import PhrasingTable

    table = PhrasingTable()
    kinds, lang = _instruction_batch()
    out = table.apply(lang, 1.0, 0.0, np.random.default_rng(3))
    assert torch.equal(out, table.apply(lang, 1.0, 0.0, np.random.default_rng(3)))
    assert torch.equal(out[4:], lang[4:])  # pose goal and custom text untouched
    for i, k in enumerate(kinds[:4]):
        names = table.bank[table.kinds.index(k)][0]  # the object's own name in every training phrasing
        assert any(torch.equal(out[i], v) for v in names), k
        assert (out[i] @ lang[i]) < 0.999 or torch.equal(out[i], lang[i])
    aliased = table.apply(lang, 1.0, 1.0, np.random.default_rng(4))
    for i, k in enumerate(kinds[:4]):
        words = table.bank[table.kinds.index(k)][1:]
        assert any(torch.equal(aliased[i], v) for w in words for v in w), k
    assert torch.equal(table.apply(lang, 0.0, 1.0, np.random.default_rng(3)), lang)
    # the bank holds the phrasings themselves, with the object's name in place
    box = table.bank[table.kinds.index("box")][0]
    assert torch.allclose(box[1], torch.from_numpy(language.embed("go to the box")))
    with pytest.raises(ValueError, match="instruction_phrasings"):
        TrainConfig(instruction_phrasings=float("nan"))


class _StaysOnPath:
    """The supervisor as a policy: it never derails, so there is no recovery data to mine."""

    def __init__(self):
        from infravla import PolicySpec

        self.spec = PolicySpec(onboard_size=16, cctv_size=16)

    def reset(self, scenario):
        from infravla.eval.rollout import PlanFollower

        self._sup = PlanFollower(scenario)

    def act(self, obs):
        return self._sup({"pose": obs.pose})


class _StraightAhead:
    """A policy that always drives straight on: it derails from any demonstration that turns."""

    def __init__(self):
        from infravla import PolicySpec

        self.spec = PolicySpec(onboard_size=16, cctv_size=16)

    def reset(self, scenario):
        pass

    def act(self, obs):
        return np.stack([0.3 * np.arange(1, 9), np.zeros(8), np.ones(8), np.zeros(8)], 1)  # (x, y, cos, sin)


def test_recovery_around_any_start_mines_only_scenes_that_start_anywhere_from_their_start(tmp_path, data):
    """``around: any-start`` draws from the odd scenes of a mixed-start dataset only and rolls each out
    from its own start; a dataset with the paper's starts has none and says so before mining."""
    from infravla.data.recovery import RecoveryConfig, candidates, mine
    from infravla.data.store import Dataset, DatasetError

    mixed = tmp_path / "mixed"
    generate(DatagenConfig("semantic", 6, seed=3, sim=SIM, start="mixed"), mixed, progress=False)
    ds = Dataset(mixed, split="train")
    cfg = RecoveryConfig(k=2, seed=0, around="any-start", max_extra_steps=4)
    pool = candidates(ds, cfg)
    assert pool and {ds.trajectories[i]["scene"] % 2 for i in pool} == {1}
    assert len(pool) == sum(t["scene"] % 2 for t in ds.trajectories)  # every odd scene's trajectories
    m = mine(_StraightAhead(), mixed, tmp_path / "rec", cfg, progress=False)
    meta = json.loads((tmp_path / "rec" / "dataset.json").read_text())
    assert m["mined"] == 2 and meta["recovery"]["around"] == "any-start"
    assert all(t["trajectory"] in pool and t["spawn_step"] == 0 for t in meta["trajectories"])
    with pytest.raises(DatasetError, match="scenes that start anywhere"):
        mine(_StraightAhead(), data, tmp_path / "none", cfg, progress=False)
    assert not (tmp_path / "none").exists()
    r = cli(
        "mine-recovery", "--checkpoint", "x", "--data", str(mixed), "--out", str(tmp_path / "y"), "--around", "near"
    )
    assert r.returncode == 2 and "around" in r.stderr and not (tmp_path / "y").exists()


def test_base_then_infravla_then_eval(tmp_path, data):
    base = train(
        TrainConfig(
            data=str(data),
            steps=6,
            batch=4,
            lr=1e-3,
            lora=False,
            policy={**POLICY, "use_cctv": False},
            val_every=3,
            save_every=100,
            vision_init=None,
        ),
        tmp_path / "base",
        progress=False,
    )
    assert not base["use_cctv"]
    # A cosine schedule and instruction noise, so the resume check below also covers a rate that changes
    # with the step and noise drawn per step.
    cfg = json.dumps(
        {
            "data": str(data),
            "steps": 6,
            "batch": 4,
            "lr": 1e-3,
            "init": str(tmp_path / "base" / "policy"),
            "policy": {"use_cctv": True},
            "lora": True,
            "val_every": 3,
            "save_every": 3,
            "schedule": "cosine",
            "warmup": 2,
            "instruction_noise": 0.05,
            "instruction_aliases": 0.5,
        }
    )
    (tmp_path / "stage1.json").write_text(cfg)
    r = cli("train", "--config", str(tmp_path / "stage1.json"), "--out", str(tmp_path / "s1"), "--quiet", "--json")
    assert r.returncode == 0, r.stderr
    model, meta = load_policy(tmp_path / "s1" / "policy")
    assert model.cfg.use_cctv and meta["task"] == "semantic"
    curve = json.loads((tmp_path / "s1" / "curve.json").read_text())
    assert "val_snippet_loss" in curve[-1] and (tmp_path / "s1" / "curve.png").exists()
    # Every validation frame of this tiny set is inside the curve's sample, so the saved (merged) policy
    # scores what training saw on its LoRA-wrapped model.
    full = validation_loss(tmp_path / "s1" / "policy", data, progress=False)
    assert full["val_frames"] <= 240 and full["val_loss"] == pytest.approx(curve[-1]["val_loss"], rel=1e-3, abs=1e-5)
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
    r = cli(
        "eval",
        "--checkpoint",
        str(tmp_path / "s1" / "policy"),
        "--scenarios",
        str(_two_scenarios(tmp_path)),
        "--out",
        str(tmp_path / "eval.json"),
        "--max-steps",
        "4",
        "--repeats",
        "2",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert ev["rollouts"] == 4 and len(ev["records"]) == 4 and "sr" in ev and "clearance_m" in ev
    assert len(ev["sr_per_repeat"]) == 2 and [rec["repeat"] for rec in ev["records"]] == [0, 0, 1, 1]
    assert np.array(ev["records"][0]["predictions"]).shape[1:] == (8, 4)
    # ... and read back by the failure report, every rollout counted once.
    r = cli("failures", str(tmp_path / "eval.json"), "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["rollouts"] == 4 and rep["success"] + sum(rep["failures"].values()) == 4


def _two_scenarios(tmp_path):
    from infravla.tasks import generators as gen

    d = tmp_path / "scen"
    d.mkdir()
    for sc in gen.testset("semantic", "test")[:2]:
        (d / f"{sc.name}.json").write_text(sc.to_json())
    return d


def test_bad_checkpoints_get_clear_messages(tmp_path, data):
    train(
        TrainConfig(
            data=str(data), steps=1, batch=2, lora=False, policy={**POLICY, "use_cctv": False}, vision_init=None
        ),
        tmp_path / "b",
        progress=False,
    )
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

    model = build_policy(TrainConfig(lora=False))
    enc, head = load_vision(SHIPPED_VISION)
    for k, v in enc.state_dict().items():
        assert torch.equal(model.onboard.encoder.state_dict()[k], v)
        assert torch.equal(model.cctv.encoder.state_dict()[k], v)  # the CCTV branch copies the on-board one
    assert torch.equal(model.cctv.align.proj.weight, head.proj.weight)


def test_mixture_weights_give_each_group_its_share():
    from infravla.train.finetune import mixture_weights

    a = np.zeros(100, bool)
    a[:10] = True
    rec = np.zeros(100, bool)
    rec[90:] = True
    w = mixture_weights([a, ~a & ~rec, rec], [0.8, 0.0, 0.2])
    assert w[a].sum() == pytest.approx(0.8) and w[rec].sum() == pytest.approx(0.2) and w[~a & ~rec].sum() == 0
    with pytest.raises(ValueError, match="no frames"):
        mixture_weights([a, ~a, np.zeros(100, bool)], [0.5, 0.0, 0.5])


def test_stem_features_give_the_same_prediction_as_images():
    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.policy.modeling_infravla import InfraVLAPolicy

    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig.from_dict({**POLICY, "freeze_vision_stem": True})).eval()
    ob = torch.randint(0, 255, (2, 16, 16, 3), dtype=torch.uint8)
    cc = torch.randint(0, 255, (2, 4, 32, 32, 3), dtype=torch.uint8)
    g, lang = torch.zeros(2, 5), torch.randn(2, 384)
    with torch.no_grad():
        direct = m(ob, g, lang, cc)
        f_ob = m.onboard.stem(ob, 1)
        f_cc = m.cctv.stem(cc.flatten(0, 1), m.cfg.cctv_pool).view(2, 4, -1, f_ob.shape[-1])
        cached = m(f_ob, g, lang, f_cc)
    assert torch.allclose(direct, cached, atol=1e-5)


def test_object_in_view_needs_the_fov_and_a_clear_line_of_sight():
    from infravla import floorplan as fp
    from infravla.tasks import generators as gen
    from infravla.train.finetune import object_in_view

    sc = gen.testset("semantic", "test")[0]
    o = sc.target_object()
    aisle = next(a for a in fp.AISLES.values() if a.contains(o.x, o.y))
    toward = 1.0 if o.x - aisle.x0 > aisle.x1 - o.x else -1.0  # approach from the aisle's longer side
    x = o.x - 3.0 * toward
    facing = 0.0 if toward > 0 else np.pi
    assert object_in_view(sc, (x, o.y, facing))
    assert not object_in_view(sc, (x, o.y, facing + np.pi))
    assert not object_in_view(sc, (x, -o.y, facing))  # the same spot in the other aisle: a shelf between
    assert not object_in_view(sc, (sc.start.x, sc.start.y, sc.start.yaw))  # the task's premise


def test_recovery_rule_finds_derailment_and_return():
    from infravla.data.recovery import derailment, path_distance

    demo = np.stack([np.linspace(0, 5, 16), np.zeros(16), np.zeros(16)], 1)
    assert path_distance(np.array([[2.0, 0.3], [6.0, 0.0]]), demo[:, :2]) == pytest.approx([0.3, 1.0])
    roll = np.stack([np.linspace(0, 5, 11), [0, 0, 0.01, 0.04, 0.2, 0.45, 0.6, 0.9, 1, 1, 1], np.zeros(11)], 1)
    assert derailment(roll, demo, 0.5, 0.05) == (3, 6)  # first beyond d_r; last earlier within eps_on
    assert derailment(demo, demo, 0.5, 0.05) is None


def test_route_error_rule_names_only_aisles_the_demonstration_never_uses():
    from infravla import floorplan as fp
    from infravla.data.recovery import foreign_aisles

    def through(*aisles):  # a path visiting the aisles' centres in order (poses, yaw unused)
        pts = [((r.x0 + r.x1) / 2, (r.y0 + r.y1) / 2) for r in (fp.AISLES[a] for a in aisles)]
        return np.array([[x, y, 0.0] for x, y in pts])

    demo = through("WN", "EN")
    assert foreign_aisles(through("WN"), demo) == []  # fell short on its own route: a driving error
    assert foreign_aisles(through("WS", "ES"), demo) == ["WS", "ES"]
    assert foreign_aisles(through("WS", "WN", "EN"), demo) == ["WS"]  # wrong aisle first, then back


def test_base_goals_frozen_stems_and_stage_two(tmp_path, data, monkeypatch):
    """Base pretraining goals and cached stems, stage 1, recovery mining from it, stage 2 on the mixture."""
    monkeypatch.setenv("INFRAVLA_CACHE", str(tmp_path / "cache"))
    pol = {**POLICY, "freeze_vision_stem": True}
    train(
        TrainConfig(
            data=str(data),
            steps=4,
            batch=4,
            lr=1e-3,
            lora=False,
            policy={**pol, "use_cctv": False},
            goals="base",
            val_every=2,
            vision_init=None,
        ),
        tmp_path / "base",
        progress=False,
    )
    assert list((tmp_path / "cache" / "stems").glob("*.safetensors"))  # frames encoded once, cached
    s1 = train(
        TrainConfig(data=str(data), steps=4, batch=4, lr=1e-3, init=str(tmp_path / "base" / "policy"), val_every=2),
        tmp_path / "s1",
        progress=False,
    )
    assert s1["use_cctv"] and (tmp_path / "s1" / "adapters" / "adapter_config.json").exists()  # peft's format
    r = cli(
        "mine-recovery",
        "--checkpoint",
        str(tmp_path / "s1" / "policy"),
        "--data",
        str(data),
        "--out",
        str(tmp_path / "rec"),
        "--k",
        "2",
        "--quiet",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    meta = json.loads((tmp_path / "rec" / "dataset.json").read_text())
    assert meta["kind"] == "recovery" and meta["mined"] == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".rec")]  # no temporary folder left
    for t in meta["trajectories"]:
        assert t["t_on"] <= t["takeover"] <= t["t_off"] and t["frames"] >= 1
    # A mining that fails (here: a policy that never derails, the supervisor) keeps the set it would replace.
    from infravla.data.recovery import RecoveryConfig, mine

    before = sorted(p.name for p in (tmp_path / "rec").rglob("*"))
    with pytest.raises(RuntimeError, match="never derailed"):
        mine(_StaysOnPath(), data, tmp_path / "rec", RecoveryConfig(k=1), progress=False)
    assert sorted(p.name for p in (tmp_path / "rec").rglob("*")) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".rec")]
    cfg = TrainConfig(
        data=str(data),
        steps=3,
        batch=4,
        lr=1e-3,
        init=str(tmp_path / "s1" / "policy"),
        recovery=str(tmp_path / "rec"),
        mix=[0.8, 0.0, 0.2],
        val_every=3,
    )
    s2 = train(cfg, tmp_path / "s2", progress=False)
    assert s2["use_cctv"] and load_policy(tmp_path / "s2" / "policy")[1]["task"] == "semantic"
    # A demonstration dataset is not recovery data, alone or in a list of them.
    for bad in (str(data), [str(tmp_path / "rec"), str(data)]):
        with pytest.raises(ValueError, match="not a recovery dataset"):
            train(TrainConfig(**{**cfg.__dict__, "recovery": bad}), tmp_path / "bad", progress=False)
    # Several recovery datasets share the recovery share by their frames, as one would.
    from infravla.data.store import ConcatFrames, Dataset
    from infravla.train.finetune import frame_weights

    demos, rec = Dataset(data, split="train"), Dataset(tmp_path / "rec")
    w = frame_weights(TrainConfig(mix=[0.8, 0.0, 0.2]), ConcatFrames([demos, rec, rec]))
    n = len(demos)
    assert w[n:].sum() == pytest.approx(0.2) and w[n : n + len(rec)].sum() == pytest.approx(0.1)
    assert w[n : n + len(rec)].tolist() == w[n + len(rec) :].tolist()


def test_batcher_gathers_cached_stems_across_parts_as_one_sequence(data):
    """Stage 2's stems stay one tensor per part (no concatenated copy); a batch mixing the parts must read
    exactly what indexing their concatenation would."""
    from infravla.data.store import ConcatFrames, Dataset
    from infravla.train.finetune import FrameBatcher

    ds = Dataset(data)
    cf = ConcatFrames([ds, ds])
    g = torch.Generator().manual_seed(0)
    stems = [
        {
            "onboard": torch.randn(len(ds), 4, 3, generator=g).half(),
            "cctv": torch.randn(len(ds), 2, 4, 3, generator=g).half(),
        }
        for _ in range(2)
    ]
    idx = np.array([len(ds) + 3, 0, 2 * len(ds) - 1, 5, len(ds)])
    x, _, _ = FrameBatcher(cf, use_cctv=True, stems=stems)(idx)
    for k, got in (("onboard", x[0]), ("cctv", x[3])):
        want = torch.cat([s[k] for s in stems])[torch.from_numpy(idx)].float()
        assert got.dtype == torch.float32 and torch.equal(got, want)
    with pytest.raises(ValueError, match="stems for 1 parts"):
        FrameBatcher(cf, use_cctv=True, stems=stems[:1])


def test_stem_cache_keeps_each_cctv_pooling_apart(tmp_path, data, monkeypatch):
    """The Table VI 16-tokens layout must not read the 64-token features another run cached for the same
    data and stems (it crashed on them), and a cached file of the wrong shape is recomputed."""
    from infravla.data.store import Dataset
    from infravla.train.finetune import build_policy
    from infravla.train.stems import cache_dir, encode_dataset

    def policy(tokens_per_view):
        torch.manual_seed(0)  # same stem weights, so only the pooling tells the two layouts apart
        return build_policy(
            TrainConfig(
                lora=False,
                vision_init=None,
                policy={**POLICY, "freeze_vision_stem": True, "cctv_tokens_per_view": tokens_per_view},
            )
        )

    monkeypatch.setenv("INFRAVLA_CACHE", str(tmp_path / "cache"))
    ds = Dataset(data)
    shapes = {}
    for n in (4, 1, 4):
        shapes[n] = encode_dataset(policy(n), ds, None, True, progress=False)["cctv"].shape
        assert shapes[n][2] == n
    files = sorted(cache_dir().glob("*-cctv-*.safetensors"))
    assert len(files) == 2
    wrong = next(f for f in files if "pool4" in f.name)  # 1 token per view: 16 cells pooled 4x4
    right = next(f for f in files if "pool2" in f.name)
    wrong.write_bytes(right.read_bytes())  # as a cache written under the old key would look
    assert encode_dataset(policy(1), ds, None, True, progress=False)["cctv"].shape == shapes[1]


def test_table_six_switches_apply_on_top_of_an_initial_checkpoint(tmp_path, data):
    from infravla.train.finetune import build_policy

    train(
        TrainConfig(
            data=str(data), steps=1, batch=2, lora=False, policy={**POLICY, "use_cctv": False}, vision_init=None
        ),
        tmp_path / "b",
        progress=False,
    )
    init = str(tmp_path / "b" / "policy")
    m = build_policy(TrainConfig(init=init, lora=False, policy={"cctv_tokens_per_view": 1, "cctv_first": True}))
    assert m.cfg.cctv_first and m.cctv_pos.shape[0] == 1
    assert build_policy(TrainConfig(init=init, lora=False, policy={"shared_cctv_encoder": True})).cctv is None
    with pytest.raises(ValueError, match="cannot change on an initial checkpoint"):
        build_policy(TrainConfig(init=init, policy={"d_model": 64}))


def test_a_patch_stem_cctv_branch_gets_its_own_stage_zero_on_the_shipped_base():
    """cctv_stem "patch" on an initial checkpoint without CCTV: the CCTV encoder is the shipped patch
    stage 0 (checkpoints/vision-patch), not a copy of the on-board one, which stays the base's; the
    config must give the CCTV branch an encoder of its own."""
    from infravla.errors import ConfigError
    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.policy.vision import SHIPPED_VISION_PATCH, VisionConfig, load_vision_state
    from infravla.train.finetune import build_policy

    m = build_policy(TrainConfig(init="base", lora=False, policy={"cctv_stem": "patch", "cctv_read_only": True}))
    enc, align = load_vision_state(SHIPPED_VISION_PATCH)
    assert len(m.cctv.encoder.convs) == 3 and m.cctv.encoder.convs[0].kernel_size == (8, 8)
    assert all(torch.equal(v, enc[k]) for k, v in m.cctv.encoder.state_dict().items())
    assert all(torch.equal(v, align[k]) for k, v in m.cctv.align.state_dict().items())
    base, _ = load_policy("base")
    assert all(torch.equal(v, base.onboard.state_dict()[k]) for k, v in m.onboard.state_dict().items())
    with pytest.raises(ConfigError, match="cctv_stem: 'patch' needs a CCTV encoder of its own"):
        InfraVLAConfig(cctv_stem="patch", shared_cctv_encoder=True)
    with pytest.raises(ConfigError, match="vision.stem: 'patch' must be"):
        InfraVLAConfig(vision=VisionConfig(stem="patch"))


def test_the_robots_pose_is_added_to_an_initial_checkpoint_trained_and_kept(tmp_path, data):
    """robot_pose on top of a checkpoint: the pose MLP is added at zero, trained in full (under LoRA too),
    saved with the policy, and a later stage that does not mention it keeps it."""
    from infravla.policy.checkpoint import load_policy
    from infravla.train.finetune import build_policy

    train(
        TrainConfig(data=str(data), steps=1, batch=2, lora=False, policy=POLICY, vision_init=None),
        tmp_path / "a",
        progress=False,
    )
    init = str(tmp_path / "a" / "policy")
    train(
        TrainConfig(data=str(data), steps=3, batch=4, lr=1e-2, init=init, policy={"robot_pose": True}, val_every=3),
        tmp_path / "p",
        progress=False,
    )
    m, _ = load_policy(tmp_path / "p" / "policy")
    assert m.cfg.robot_pose and m.pose_mlp[2].weight.abs().sum() > 0  # trained away from its zero start
    assert build_policy(TrainConfig(init=str(tmp_path / "p" / "policy"), lora=False)).cfg.robot_pose


def test_alias_scenarios_script_writes_loadable_scenarios_naming_training_aliases(tmp_path):
    from infravla.tasks.scenario import Scenario
    from infravla.train.aliases import TRAINING_ALIASES

    script = Path(__file__).resolve().parents[1] / "scripts" / "alias_scenarios.py"
    r = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    files = sorted(tmp_path.glob("*.json"))
    assert len(files) == 96
    for f in files:
        sc = Scenario.from_json(f.read_text())
        assert sc.instruction in {f"move toward the {w}" for w in TRAINING_ALIASES[sc.target]}


def test_every_shipped_config_parses_and_says_what_it_is():
    from infravla.train.configs import resolve

    configs = sorted((Path(__file__).resolve().parents[1] / "infravla" / "configs").glob("*.json"))
    assert len(configs) >= 17  # a row per table of the paper (II, IV, V, VI, VII) and the base
    for path in configs:
        assert "about" in json.loads(path.read_text()), f"{path.name}: says nothing about itself"
        cfg = TrainConfig.from_dict(resolve(path))  # unknown fields raise
        assert cfg.about, f"{path.name}: no 'about'"
        assert cfg.data, f"{path.name}: no dataset"
        if cfg.recovery is not None:  # stage 2 needs the Table I shares of its three groups
            assert cfg.mix is not None and len(cfg.mix) == 3 and abs(sum(cfg.mix) - 1) < 1e-9, path.name


def test_decision_share_splits_the_snippet_mass(data):
    import h5py

    from infravla.data.store import ConcatFrames, Dataset
    from infravla.train.finetune import frame_weights

    part = Dataset(data, split="train")
    ds = ConcatFrames([part])
    # Decision frames: the snippet frames before each pair's split (semantic rule: 3 before, 0 after).
    assert ds.decision.any() and not (ds.decision & ~ds.snippet).any() and (ds.snippet & ~ds.decision).any()
    for si, path in enumerate(part.files):
        with h5py.File(path) as f:
            if f.attrs["split"] != "train":
                continue
            for (a, b), t in zip(f["pairs"][()], f["pair_split"][()]):
                for k in (a, b):
                    rows = (part.frame_scene == si) & (part.frame_traj == k)
                    steps = part.frame_step[rows & ds.decision]
                    assert set(range(max(0, t - 3), t)) <= set(steps.tolist())
    w = frame_weights(TrainConfig(data=str(data), decision_share=0.3), ds)
    assert w[ds.decision].sum() == pytest.approx(0.3)
    assert w[ds.snippet & ~ds.decision].sum() == pytest.approx(0.2)  # Table I's 0.5 minus the decision share
    assert w[~ds.snippet].sum() == pytest.approx(0.5)
    np.testing.assert_allclose(frame_weights(TrainConfig(data=str(data)), ds), sampling_weights(ds.snippet, 0.5))
    with pytest.raises(ValueError, match="below the snippet share"):
        frame_weights(TrainConfig(data=str(data), decision_share=0.6), ds)
    with pytest.raises(ValueError, match="decision_share needs upsample"):
        TrainConfig(decision_share=0.3, upsample=False)
    with pytest.raises(ValueError, match="decision_share needs upsample"):
        TrainConfig(decision_share=0.3, mix=[0.5, 0.0, 0.5])


def test_decision_frames_know_their_counterfactual_partner(data):
    """Each decision frame points at the same step of its pair's other trajectory, itself a decision
    frame; no other frame has a partner; a ConcatFrames moves the partners with their part's offset."""
    import h5py

    from infravla.data.store import ConcatFrames, Dataset

    part = Dataset(data, split="train")
    has = part.partner >= 0
    assert has.any() and (has == part.decision).all()
    k, p = np.flatnonzero(has), part.partner[has]
    assert (part.frame_step[k] == part.frame_step[p]).all() and (part.frame_scene[k] == part.frame_scene[p]).all()
    assert (part.frame_traj[k] != part.frame_traj[p]).all() and part.decision[p].all()
    pairs = {(part.frame_scene[i], *sorted((part.frame_traj[i], part.frame_traj[j]))) for i, j in zip(k, p)}
    for si, path in enumerate(part.files):  # only real pairs of the scene file are partners
        with h5py.File(path) as f:
            real = {(si, *sorted((int(a), int(b)))) for a, b in f["pairs"][()]}
        assert {q for q in pairs if q[0] == si} <= real
    both = ConcatFrames([part, part])
    n = len(part)
    assert (both.partner[:n] == part.partner).all()
    assert (both.partner[n:][has] == part.partner[has] + n).all() and (both.partner[n:][~has] == -1).all()


def test_pair_loss_fits_the_difference_and_adds_to_the_first_step(tmp_path, data):
    from infravla.data.store import ConcatFrames, Dataset
    from infravla.train.finetune import frame_weights, pair_difference_loss

    t = torch.randn(5, 8, 4)
    u = torch.randn(5, 8, 4)
    # Predictions off by a common error but with the labels' difference cost nothing; a policy blind to
    # what tells the pair apart (the same prediction for both) pays the labels' difference.
    assert float(pair_difference_loss(t + 0.3, u + 0.3, t, u)) == pytest.approx(0.0, abs=1e-6)
    assert float(pair_difference_loss(t, t, t, u)) == pytest.approx(float(((t - u) ** 2).sum(-1).mean()), rel=1e-5)
    with pytest.raises(ValueError, match="pair_weight"):
        TrainConfig(pair_weight=-1.0)
    base = train(
        TrainConfig(
            data=str(data),
            steps=1,
            batch=4,
            lr=1e-3,
            lora=False,
            policy={**POLICY, "use_cctv": False},
            val_every=100,
            vision_init=None,
        ),
        tmp_path / "base",
        progress=False,
    )
    assert base["steps"] == 1
    cfg = dict(data=str(data), steps=1, batch=16, lr=1e-3, init=str(tmp_path / "base" / "policy"), val_every=100)
    ds = ConcatFrames([Dataset(data, split="train")])
    idx = np.random.default_rng([0, 0]).choice(len(ds), 16, p=frame_weights(TrainConfig(**cfg), ds))
    assert (ds.partner[idx] >= 0).any()  # the first batch holds decision frames, so the pair term acts
    plain = train(TrainConfig(**cfg), tmp_path / "plain", progress=False)["final"]["loss"]
    paired = train(TrainConfig(**cfg, pair_weight=1.0), tmp_path / "paired", progress=False)["final"]["loss"]
    assert paired > plain + 1e-4  # the same first batch and weights: the waypoint loss plus the pair term


def _script(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_blocker_probe_reads_a_label_the_features_carry_and_not_one_they_lack():
    bp = _script("blocker_probe")
    rng = np.random.default_rng(0)
    scenes = np.repeat(np.arange(40), 10)  # a label holds for a whole scene, as a blocking pattern does
    labels = rng.random((40, 3)) < 0.4
    frames = {"labels": labels[scenes], "scene": scenes, "start_y": rng.uniform(-6, 6, len(scenes))}
    carried = labels[scenes].astype(float) + 0.15 * rng.standard_normal((len(scenes), 3))
    noise = rng.standard_normal((40, 30))[scenes]  # tells the scenes apart, so a probe could memorise them
    res = bp.probe({"carried": carried, "noise": noise}, frames)
    for target in bp.TARGETS:
        assert res[f"carried/{target}"]["all"] > 0.95
        # Cross-validated over scenes: what identifies a scene cannot carry its label into a held-out fold.
        assert res[f"noise/{target}"]["all"] < 0.7


def test_pair_error_probe_splits_the_error_into_common_and_differential_parts(data):
    from infravla.data.store import Dataset

    pe = _script("pair_error_probe")
    rng = np.random.default_rng(0)
    la, lb = rng.standard_normal((50, 32)), rng.standard_normal((50, 32))
    mean = (la + lb) / 2  # a policy that cannot tell the pair apart predicts their mean
    blind = pe.split(mean - la, mean - lb)
    assert blind["common_share"] == 0.0 and blind["differential_mse"] == blind["mse"] > 0
    offset = rng.standard_normal((50, 32))  # tells them apart exactly, both shifted alike
    shifted = pe.split(offset, offset)
    assert shifted["common_share"] == 1.0 and shifted["mse"] == pytest.approx(float((offset**2).mean()), abs=1e-5)
    ea, eb = rng.standard_normal((50, 32)), rng.standard_normal((50, 32))
    s = pe.split(ea, eb)
    assert s["mse"] == pytest.approx((ea**2 + eb**2).mean() / 2, abs=1e-5)
    assert s["common_mse"] + s["differential_mse"] == pytest.approx(s["mse"], abs=2e-5)
    # Every decision frame with a partner, each unordered pair once.
    ds = Dataset(data)
    frames = pe.pair_frames(ds, stride=1)
    pairs = {frozenset((int(k), int(ds.partner[k]))) for k in np.flatnonzero(ds.partner >= 0)}
    got = [frozenset((int(a), int(b))) for a, b in zip(frames["a"], frames["b"])]
    assert len(got) == len(set(got)) == len(pairs) > 0 and set(got) == pairs
    assert (ds.partner[frames["a"]] == frames["b"]).all()


def test_seed_summary_gives_the_mean_and_sample_std_and_names_a_missing_run():
    ss = _script("seed_summary")
    runs = {"a": {"sr": 1.0, "route_share": 0.9}, "b": {"sr": 0.5, "route_share": 0.7}, "c": {"sr": 0.9}}
    s = ss.summarize(runs, ["a", "b"])
    assert s["runs"] == 2 and "clearance_m" not in s
    assert s["sr"]["mean"] == pytest.approx(0.75) and s["sr"]["std"] == pytest.approx(0.5 / 2**0.5)
    with pytest.raises(KeyError, match="missing"):
        ss.summarize(runs, ["a", "missing"])
    with pytest.raises(ValueError, match="route_share is in only 2 of the 3"):
        ss.summarize(runs, ["a", "b", "c"])
    # figures are rounded half up, as the docs write them (float formatting would give 81.2 and 31.2)
    assert ss.fmt(0.8125, 100, 1) == "81.3" and ss.fmt(0.3125, 100, 1) == "31.3"
    assert ss.fmt(0.3646, 100, 1) == "36.5" and ss.fmt(1.0, 100, 1) == "100.0" and ss.fmt(1.172, 1, 2) == "1.17"


def test_anystart_breakdown_groups_each_scenario_by_the_start_it_was_drawn_with():
    """The breakdown reads a scenario's start kind and heading from its index; the split itself says what
    each start is, so the two must agree for every scenario of both tasks."""
    from infravla.tasks.generators import anystart_scenarios, facing_away

    ab = _script("anystart_breakdown")
    for task in ("semantic", "spatial"):
        split = anystart_scenarios(task)
        for i, (sc, kind) in enumerate(split):
            goal = (
                next((o.x, o.y) for o in sc.objects if o.kind == sc.target)
                if task == "semantic"
                else (sc.goal.x, sc.goal.y)
            )
            record = {"scenario": sc.name, "success": True, "collision": False, "steps": 40}
            rows, _ = ab.breakdown([record])
            assert rows[kind][0] == 1, (sc.name, kind)
            if rows["facing away"][0]:  # an "any heading" start may face away by chance, not the other way
                assert facing_away(sc.start, goal), sc.name
        records = [
            {"scenario": sc.name, "success": i % 4 == 0, "collision": i % 4 == 1, "steps": 5 + i}
            for i, (sc, _) in enumerate(split)
        ]
        rows, early = ab.breakdown(records)
        assert rows["all"] == [12, 12, 48] and sum(rows[k][2] for k in ("free", "shelf_end", "wall")) == 48
        assert rows["facing away"][2] == rows["any heading"][2] == 24
        assert early == sum(1 for i in range(48) if i % 4 == 1 and 5 + i <= 8)
    with pytest.raises(ValueError, match="not an anystart scenario"):
        ab.breakdown([{"scenario": "semantic-test-000-barrel", "success": True, "collision": False, "steps": 1}])


def test_configs_that_extend_another_resolve_to_the_recipes_they_always_were():
    """``extends`` took the repeated fields out of the shipped configs; each resolves to the fields it had
    before (tests/data/resolved_configs.json; only the inference-only instruction_vocabulary was added to
    the semantic configs that lacked it, and use_cctv moved into policy when TrainConfig.policy became an
    InfraVLAConfig), so every recipe trains exactly as it did."""
    from infravla.train.configs import SHIPPED, resolve

    want = json.loads((Path(__file__).parent / "data" / "resolved_configs.json").read_text())
    assert sorted(want) == sorted(p.stem for p in SHIPPED.glob("*.json"))
    for name, doc in want.items():
        assert resolve(name) == doc, name
    # from 384 fields before extends; new configs add only their own (spatial-anystart-pose: 6) ...
    assert sum(len(json.loads(p.read_text())) for p in SHIPPED.glob("*.json")) < 210
    for p in SHIPPED.glob("*.json"):  # ... and none repeats a value of the config it extends
        doc = json.loads(p.read_text())
        if "extends" in doc:
            parent = resolve(doc["extends"])
            for k, v in doc.items():
                if k != "about" and isinstance(v, dict) and isinstance(parent.get(k), dict):
                    assert not {kk: vv for kk, vv in v.items() if parent[k].get(kk) == vv}, (p.stem, k)
                elif k != "about":
                    assert parent.get(k, object()) != v, (p.stem, k)


def test_extends_merges_objects_rejects_cycles_and_names_the_file(tmp_path):
    from infravla.errors import ConfigError
    from infravla.train.configs import resolve

    (tmp_path / "a.json").write_text(json.dumps({"about": "a", "steps": 5, "policy": {"d_model": 64, "n_layers": 2}}))
    (tmp_path / "b.json").write_text(json.dumps({"about": "b", "extends": "a.json", "policy": {"n_layers": 3}}))
    assert resolve(tmp_path / "b.json") == {"about": "b", "steps": 5, "policy": {"d_model": 64, "n_layers": 3}}
    (tmp_path / "c.json").write_text(json.dumps({"extends": "d.json"}))
    (tmp_path / "d.json").write_text(json.dumps({"extends": "c.json"}))
    with pytest.raises(ConfigError, match="extends itself"):
        resolve(tmp_path / "c.json")
    (tmp_path / "e.json").write_text(json.dumps({"extends": "nowhere"}))
    with pytest.raises(ConfigError, match="'nowhere': no such config file"):
        resolve(tmp_path / "e.json")
    r = cli("train", "--config", str(tmp_path / "e.json"), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "nowhere" in r.stderr and not (tmp_path / "out").exists()


def test_a_pose_policy_trains_and_its_camera_embedding_learns(tmp_path, data):
    """camera_embedding "pose" through the real trainer: the camera MLP is trained (in full under LoRA too)."""
    import torch

    from infravla.policy.checkpoint import load_policy
    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.policy.modeling_infravla import InfraVLAPolicy, wrap_lora

    pol = {**POLICY, "camera_embedding": "pose"}
    weights = {}
    for steps in (1, 3):  # the same seed: what differs is what the two extra steps trained
        cfg = TrainConfig(
            data=str(data), steps=steps, batch=4, lr=1e-2, lora=False, policy=pol, val_every=steps, vision_init=None
        )
        train(cfg, tmp_path / f"pose{steps}", progress=False)
        m, _ = load_policy(tmp_path / f"pose{steps}" / "policy")
        assert m.cfg.camera_embedding == "pose"
        weights[steps] = m.camera_mlp[0].weight.detach()
    assert not torch.equal(weights[1], weights[3])
    peft = wrap_lora(InfraVLAPolicy(InfraVLAConfig.from_dict(pol)))
    trainable = {n for n, p in peft.named_parameters() if p.requires_grad}
    assert any("camera_mlp" in n for n in trainable)
