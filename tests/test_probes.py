"""The shortcut probes on policies trained here from scratch, and on a planted dependency."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from factories import TINY_POLICY, write_cue_dataset

from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.modeling_infravla import InfraVLAPolicy
from infravla.probes.attribution import attribute, overlay_grid
from infravla.probes.counterfactual import ProbeError, ablation_probe, swap_probe
from infravla.probes.run import SHORTCUT, USES_CAMERAS, run_probes
from infravla.train.finetune import TrainConfig, train


def cli(*args):
    return subprocess.run([sys.executable, "-m", "infravla.cli", *args], capture_output=True, text=True)


def _train(data, out, use_cctv=True, steps=150):
    train(
        TrainConfig(
            data=str(data),
            steps=steps,
            batch=16,
            lr=3e-3,
            lora=False,
            upsample=False,
            vision_init=None,
            val_every=steps,
            save_every=10_000,
            policy={**TINY_POLICY, "use_cctv": use_cctv},
        ),
        out,
        progress=False,
    )
    return out / "policy"


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """Two tiny policies: one that can only get its loss down through the CCTV view, one given a shortcut."""
    root = tmp_path_factory.mktemp("probe")
    honest = _train(write_cue_dataset(root / "cctv_cue", "cctv", seed=0), root / "honest")
    copycat = _train(write_cue_dataset(root / "onboard_cue", "onboard", seed=1), root / "copycat")
    probe_cctv = write_cue_dataset(root / "probe_cctv", "cctv", scenes=6, val_scenes=0, seed=2)
    probe_onboard = write_cue_dataset(root / "probe_onboard", "onboard", scenes=6, val_scenes=0, seed=3)
    return {
        "honest": honest,
        "copycat": copycat,
        "probe_cctv": probe_cctv,
        "probe_onboard": probe_onboard,
        "root": root,
    }


def test_probe_passes_the_camera_policy_and_flags_the_shortcut(policies):
    """The check users copy into their CI: the same probe set must pass one policy and flag the other."""
    honest = run_probes(
        policies["honest"], "spatial", data=policies["probe_cctv"], attribution_frames=0, progress=False
    )
    copycat = run_probes(
        policies["copycat"], "spatial", data=policies["probe_cctv"], attribution_frames=0, progress=False
    )
    assert honest["verdict"] == USES_CAMERAS and honest["swap_score"] > 0.9, (honest["swap_score"], honest["ablation"])
    assert copycat["verdict"] == SHORTCUT, (copycat["swap_score"], copycat["ablation"])
    # Where its own on-board view shows the way, the copycat follows it against the swapped views.
    onboard = run_probes(
        policies["copycat"], "spatial", data=policies["probe_onboard"], attribution_frames=0, progress=False
    )
    assert onboard["verdict"] == SHORTCUT and onboard["swap_score"] < 0.1


def test_probe_cli_exit_codes_and_json(policies, tmp_path):
    out = tmp_path / "p.json"
    png = tmp_path / "attr.png"
    r = cli(
        "probe",
        "--checkpoint",
        str(policies["honest"]),
        "--task",
        "spatial",
        "--data",
        str(policies["probe_cctv"]),
        "--out",
        str(out),
        "--png",
        str(png),
        "--pixel-frames",
        "2",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr + r.stdout
    import cv2

    img = cv2.imread(str(png))  # one camera in this synthetic scene, drawn with its colour bar
    assert (
        img is not None
        and img.shape[0] >= 100
        and img.shape[1] >= 100
        and len(np.unique(img.reshape(-1, 3), axis=0)) > 20
    )
    doc = json.loads(out.read_text())
    assert doc["verdict"] == USES_CAMERAS and {"swap_score", "ablation", "attribution", "thresholds"} <= set(doc)
    shares = doc["attribution"]["shares"]
    assert abs(sum(shares.values()) - 1) < 1e-6
    pixels = doc["pixel_attribution"]  # integrated gradients on the ceiling pixels, beside the tokens'
    assert pixels["method"] == "integrated_gradients" and pixels["frames"] == 2
    assert abs(sum(pixels["view_shares"].values()) - 1) < 1e-3 and 0 <= pixels["top_view_agreement"] <= 1
    assert all(f["token_top_view"] in pixels["view_shares"] for f in pixels["per_frame"])
    r = cli(
        "probe",
        "--checkpoint",
        str(policies["copycat"]),
        "--task",
        "spatial",
        "--data",
        str(policies["probe_cctv"]),
        "--quiet",
    )
    assert r.returncode == 1, r.stderr + r.stdout
    # Bad input: the other task, a dataset without pairs, a dataset without snippets -> clear message, exit 2.
    r = cli(
        "probe", "--checkpoint", str(policies["honest"]), "--task", "semantic", "--data", str(policies["probe_cctv"])
    )
    assert r.returncode == 2 and "trained on the spatial task" in r.stderr
    nopairs = write_cue_dataset(tmp_path / "nopairs", "cctv", scenes=2, val_scenes=0, pairs=False)
    r = cli("probe", "--checkpoint", str(policies["honest"]), "--task", "spatial", "--data", str(nopairs))
    assert r.returncode == 2 and "no counterfactual pairs" in r.stderr
    nosnip = write_cue_dataset(tmp_path / "nosnip", "cctv", scenes=2, val_scenes=0, snippets=False)
    r = cli("probe", "--checkpoint", str(policies["honest"]), "--task", "spatial", "--data", str(nosnip))
    assert r.returncode == 2 and "snippet" in r.stderr


def test_a_few_lucky_votes_do_not_pass_a_policy():
    from infravla.probes.run import Thresholds, verdict, wilson_lower

    assert wilson_lower(24, 38, 0.95) < 0.5 < wilson_lower(96, 96, 0.95)
    abl = {"other_scene": 1.0}
    few = {"swap_score": 24 / 38, "steps_before_split": 38, "steps_after_split": 0}
    many = {"swap_score": 0.75, "steps_before_split": 400, "steps_after_split": 0}
    assert verdict(few, abl, Thresholds()) == SHORTCUT and verdict(many, abl, Thresholds()) == USES_CAMERAS


def test_a_policy_without_cctv_is_reported_not_crashed(policies, tmp_path):
    base = _train(policies["root"] / "cctv_cue", tmp_path / "nocctv", use_cctv=False, steps=2)
    r = run_probes(base, "spatial", data=policies["probe_cctv"], progress=False)
    assert r["verdict"] == "no_cctv_input" and not r["uses_cameras"] and r["swap_score"] is None


def test_ablation_moves_only_the_camera_policy(policies):
    from infravla.data.store import Dataset
    from infravla.policy.checkpoint import load_policy

    ds = Dataset(policies["probe_cctv"])
    honest = ablation_probe(load_policy(policies["honest"])[0], ds)
    copycat = ablation_probe(load_policy(policies["copycat"])[0], ds)
    assert honest["blank"] > 10 * copycat["blank"] and honest["other_scene"] > 0.2


class OneViewPolicy(InfraVLAPolicy):
    """A planted dependency: the real token pipeline, but the output reads only CCTV view ``view``."""

    view = 2

    def backbone(self, tokens, slices):
        n = self.cfg.cctv_tokens_per_view
        s = slices["cctv"].start + self.view * n
        v = tokens[:, s : s + n].mean(1)
        out = torch.tanh(v @ self.probe_w)  # (B, H*4), nonlinear so IG has work to do
        return out.view(-1, self.cfg.horizon, 4)


def test_attribution_finds_a_planted_dependency_and_is_complete():
    torch.manual_seed(0)
    cfg = InfraVLAConfig.from_dict({**TINY_POLICY, "n_cctv": 4})
    m = OneViewPolicy(cfg)
    m.probe_w = torch.randn(cfg.d_model, cfg.horizon * 4)
    rng = np.random.default_rng(0)
    ob = rng.integers(0, 255, (1, 16, 16, 3), dtype=np.uint8)
    cc = rng.integers(0, 255, (1, 4, 32, 32, 3), dtype=np.uint8)
    goal, lang = np.zeros((1, 5), np.float32), rng.normal(size=(1, 384)).astype(np.float32)
    for output in ("lateral5", "waypoints"):
        a = attribute(m, ob, goal, lang, cc, output=output)
        assert abs(sum(a.shares.values()) - 1) < 1e-6
        assert a.shares["cctv/SW"] >= 0.9, a.shares
        assert a.delta <= 0.01 * abs(a.output_change) + 1e-6
    img = overlay_grid(cc[0], a)
    assert img.shape == (32, 128, 3) and img.dtype == np.uint8


def test_swap_probe_reports_per_step_votes(policies):
    from infravla.data.store import Dataset
    from infravla.policy.checkpoint import load_policy

    r = swap_probe(load_policy(policies["honest"])[0], Dataset(policies["probe_cctv"]))
    assert r["n_pairs"] == 6 and all(len(p["steps"]) == 12 for p in r["pairs"])  # both directions, 6 steps each
    assert {"follows", "dist_own_m", "dist_swapped_m"} <= set(r["pairs"][0]["steps"][0])
    with pytest.raises(ProbeError):
        swap_probe(
            load_policy(policies["honest"])[0],
            Dataset(write_cue_dataset(policies["root"] / "np", "cctv", 2, 0, pairs=False)),
        )


def test_counterfactual_of_changes_only_the_camera_evidence():
    from infravla import floorplan as fp
    from infravla.policy.checkpoint import load_policy
    from infravla.probes.counterfactual import counterfactual_of, swap_along
    from infravla.tasks import generators as gen

    sem = gen.testset("semantic", "test")[0]
    cf = counterfactual_of(sem)
    a, b = sem.target_object(), cf.target_object()
    assert (cf.start, cf.instruction, cf.target) == (sem.start, sem.instruction, sem.target)
    assert fp.hall_quarter(a.x, a.y) != fp.hall_quarter(b.x, b.y)
    spa = next(s for s in gen.testset("spatial", "test") if s.blocked_aisles == ("WN",))
    cf = counterfactual_of(spa)
    assert cf.blocked_aisles == ("WS",) and (cf.start, cf.goal) == (spa.start, spa.goal)
    model, _ = load_policy("semantic-stage1")
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.3, 0.2]])
    r = swap_along(model, sem, counterfactual_of(sem), poses)
    assert r["pred_own"].shape == r["pred_swapped"].shape == (2, model.cfg.horizon, 4)
    assert (r["gap_m"] > 0).all()  # a camera reader's predictions move when the views change
