"""Datasets: snippet mining, the on-disk format, determinism, atomic writes and resume after a kill."""

import json
import math
import os
import random
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from conftest import TINY_SIM

from infravla.data.datagen import DatagenConfig, generate
from infravla.data.snippets import SNIPPET_RULES, SnippetRule, snippet_masks, split_step
from infravla.data.store import Dataset, DatasetError


def test_snippet_rules_are_table_one():
    s, p = SNIPPET_RULES["semantic"], SNIPPET_RULES["spatial"]
    assert (s.metric, s.before, s.after) == ("heading", 3, 0) and s.threshold == pytest.approx(math.radians(1))
    assert (p.metric, p.threshold, p.before, p.after) == ("distance", 0.75, 16, 8)


def test_split_step_and_windows():
    T = 40
    a = np.zeros((T, 3))
    a[:, 0] = np.arange(T)
    b = a.copy()
    b[20:, 1] = np.linspace(0, 5, T - 20)  # drifts apart from step 20 on
    rule = SnippetRule("distance", 0.75, 16, 8)
    t = split_step(a, b, rule)
    assert t == 20 + int(np.argmax(np.linspace(0, 5, 20) > 0.75))
    masks, splits = snippet_masks([a, b, a.copy()], [(0, 1), (0, 2)], rule)
    assert splits.tolist() == [t, -1]  # identical trajectories never split
    assert masks[0].sum() == masks[1].sum() == min(T - 1, t + 8) - max(0, t - 16) + 1
    assert not masks[2].any()
    # Heading rule: a 2 degree difference at step 2, window 3 before, 0 after -> clipped at 0.
    h1, h2 = np.zeros((10, 3)), np.zeros((10, 3))
    h2[2:, 2] = math.radians(2)
    m, s = snippet_masks([h1, h2], [(0, 1)], SNIPPET_RULES["semantic"])
    assert s.tolist() == [2] and m[0].tolist() == [True] * 3 + [False] * 7


def _gen(tmp_path, name, task="semantic", scenes=3, workers=1, seed=5, **kw):
    out = tmp_path / name
    generate(DatagenConfig(task, scenes, seed=seed, sim=TINY_SIM, **kw), out, workers=workers, progress=False)
    return out


@pytest.fixture(scope="module")
def semantic_ds(tmp_path_factory):
    return _gen(tmp_path_factory.mktemp("ds"), "sem", scenes=4)


def test_dataset_layout_and_frames(semantic_ds):
    ds = Dataset(semantic_ds)
    st = ds.stats()
    assert st["trajectories"] == 16 and st["pairs"] == 24 and st["supervisor_success"] == 1.0
    assert st["frames"] == len(ds) and st["hours"] == pytest.approx(st["frames"] / 3 / 3600, abs=1e-3)
    assert 0 < st["snippet_frames"] < st["frames"] and st["cf_snippet_share"] == pytest.approx(
        st["snippet_frames"] / st["frames"], abs=1e-4
    )
    f = ds[7]
    assert f["cctv"].shape == (4, TINY_SIM.cctv_size, TINY_SIM.cctv_size, 3) and f["cctv"].dtype == np.uint8
    assert f["onboard"].shape == (TINY_SIM.onboard_size, TINY_SIM.onboard_size, 3)
    assert f["waypoints"].shape == (8, 4)
    np.testing.assert_allclose(np.hypot(f["waypoints"][:, 2], f["waypoints"][:, 3]), 1, atol=1e-5)
    with h5py.File(ds.files[0]) as h:  # compressed, one frame per chunk
        d = h["traj_0/cctv"]
        assert d.compression == "gzip" and d.chunks == (1,) + d.shape[1:]
    # Every trajectory of a semantic scene starts at the same pose; the four targets diverge early.
    assert ds.snippet[ds.frame_step == 0].all()


def test_generation_is_deterministic_across_worker_counts(tmp_path, semantic_ds):
    other = _gen(tmp_path, "again", scenes=4, workers=2)
    assert Dataset(other).content_hash() == Dataset(semantic_ds).content_hash()
    assert Dataset(_gen(tmp_path, "seed6", scenes=4, seed=6)).content_hash() != Dataset(semantic_ds).content_hash()


def test_spatial_dataset_pairs(tmp_path):
    ds = Dataset(_gen(tmp_path, "spa", task="spatial", scenes=2))
    st = ds.stats()
    assert st["trajectories"] == 4 and st["pairs"] == 2 and st["supervisor_success"] == 1.0
    for a, b in ds.pairs:
        assert ds.trajectories[a]["snippet_frames"] > 0 and ds.trajectories[b]["snippet_frames"] > 0


def test_spatial_dataset_with_three_routes_per_scene(tmp_path):
    ds = Dataset(_gen(tmp_path, "spa3", task="spatial", scenes=1, spatial_routes=3))
    st = ds.stats()
    assert st["trajectories"] == 3 and st["pairs"] == 3 and st["supervisor_success"] == 1.0
    assert ds.meta["spatial_routes"] == 3
    # every trajectory takes part in two pairs, and each has decision frames before its splits
    assert all(ds.trajectories[t]["snippet_frames"] > 0 for t in range(3))
    assert all(ds.decision[ds.frame_traj == t].any() for t in range(3))


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "infravla.cli", *args], capture_output=True, text=True, **kw)


DATAGEN_ARGS = [
    "datagen",
    "--task",
    "semantic",
    "--scenes",
    "6",
    "--seed",
    "9",
    "--workers",
    "2",
    "--quiet",
    "--sim.cctv-size",
    str(TINY_SIM.cctv_size),
    "--sim.onboard-size",
    str(TINY_SIM.onboard_size),
]


def test_killed_run_resumes_to_the_identical_dataset(tmp_path):
    full = tmp_path / "full"
    r = _cli(*DATAGEN_ARGS, "--out", str(full))
    assert r.returncode == 0, r.stderr
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "infravla.cli", *DATAGEN_ARGS, "--out", str(killed)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    # Kill the whole process group (parent and workers) at a random moment once the first scene is written.
    deadline = time.time() + 60
    while time.time() < deadline and not list((killed / "scenes").glob("*.h5")):
        time.sleep(0.05)
    time.sleep(random.uniform(0.0, 1.5))
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = len(list((killed / "scenes").glob("*.h5")))
    # Whatever was left is readable: complete scenes only, no half-written file among them.
    Dataset(killed).stats()
    r = _cli(*DATAGEN_ARGS, "--out", str(killed), "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)  # --json: stdout is one JSON object
    assert summary["skipped_scenes"] == n_before
    assert not (killed / ".partial").exists()
    assert Dataset(killed).content_hash() == Dataset(full).content_hash()


def test_resume_with_other_settings_is_refused(semantic_ds):
    with pytest.raises(DatasetError, match="other settings.*seed"):
        generate(DatagenConfig("semantic", 4, seed=99, sim=TINY_SIM), semantic_ds, progress=False)


def test_corrupt_inputs_get_clear_errors(tmp_path, semantic_ds):
    r = _cli("dataset", "stats", str(tmp_path))
    assert r.returncode == 2 and "dataset.json is missing" in r.stderr
    bad = tmp_path / "bad"
    (bad / "scenes").mkdir(parents=True)
    (bad / "dataset.json").write_text((semantic_ds / "dataset.json").read_text())
    (bad / "scenes" / "scene_00000.h5").write_bytes(b"not hdf5")
    r = _cli("dataset", "stats", str(bad))
    assert r.returncode == 2 and "scene_00000.h5 is corrupt" in r.stderr


def test_start_jitter_and_disturbance_are_shared_by_a_scene_and_seeded(tmp_path):
    from infravla.data.datagen import scene_scenarios, scene_variety

    cfg = DatagenConfig("semantic", 8, seed=5, start_jitter_m=0.3, start_jitter_deg=20, disturbance=0.5)
    plain = DatagenConfig("semantic", 8, seed=5)
    starts = []
    for i in range(4):
        scs, _, _ = scene_scenarios(cfg, i)
        assert len({sc.start for sc in scs}) == 1  # one start per scene: the pairs stay counterfactual
        s = scs[0].start
        assert math.hypot(s.x, s.y) <= 0.3 + 1e-3 and abs(s.yaw) <= math.radians(20) + 1e-4
        starts.append(s)
        # Same objects as without variety (the variety has its own random stream).
        assert [sc.objects for sc in scs] == [sc.objects for sc in scene_scenarios(plain, i)[0]]
        a, b = scene_variety(cfg, i)[1], scene_variety(cfg, i)[1]
        np.testing.assert_array_equal(a, b)
        assert 0.35 < a.std() < 0.65
    assert len(set(starts)) == 4
    assert scene_variety(plain, 0) == ((0.0, 0.0, 0.0), None)
    with pytest.raises(ValueError, match="disturbance: -1.0 must be"):
        DatagenConfig("semantic", 8, disturbance=-1.0)
    # The settings are part of the dataset's identity: resuming with others is refused.
    out = tmp_path / "ds"
    generate(DatagenConfig("semantic", 1, seed=5, sim=TINY_SIM, disturbance=0.5), out, progress=False)
    assert Dataset(out).stats()["supervisor_success"] == 1.0
    with pytest.raises(DatasetError, match="disturbance: 0.5 there, 0.0 now"):
        generate(DatagenConfig("semantic", 1, seed=5, sim=TINY_SIM), out, progress=False)


def test_datasets_written_before_the_variety_settings_still_resume(tmp_path):
    out = _gen(tmp_path, "old", scenes=1)
    meta = json.loads((out / "dataset.json").read_text())
    for k in ("start_jitter_m", "start_jitter_deg", "disturbance", "spatial_routes"):
        del meta[k]
    (out / "dataset.json").write_text(json.dumps(meta))
    s = generate(DatagenConfig("semantic", 1, seed=5, sim=TINY_SIM), out, progress=False)
    assert s["skipped_scenes"] == 1


def test_datagen_cli_refuses_a_negative_disturbance(tmp_path):
    r = _cli(*DATAGEN_ARGS, "--out", str(tmp_path / "x"), "--disturbance", "-0.5")
    assert r.returncode == 2 and "--disturbance: -0.5 must be a finite number >= 0" in r.stderr
    assert not (tmp_path / "x").exists()


def test_any_start_scenes_start_anywhere_clear_and_keep_their_pairs(tmp_path):
    from infravla import floorplan as fp
    from infravla.data.datagen import scene_scenarios
    from infravla.supervisor.planner import route_aisles
    from infravla.tasks import generators as gen

    sem = DatagenConfig("semantic", 8, seed=3, start="any")
    starts = []
    for i in range(4):
        scs, _, pairs = scene_scenarios(sem, i)
        assert len({sc.start for sc in scs}) == 1 and len(pairs) == 6  # one start per scene: still counterfactual
        s = scs[0].start
        assert float(scs[0].obstacles().distance(s.x, s.y)) >= gen.START_CLEARANCE
        assert scs[0].objects == scene_scenarios(DatagenConfig("semantic", 8, seed=3), i)[0][0].objects
        starts.append(s)
    assert len(set(starts)) == 4 and not any(s == fp.SEMANTIC_START for s in starts)
    assert scene_scenarios(sem, 2)[0][0].start == starts[2]  # seeded
    spa = DatagenConfig("spatial", 8, seed=3, start="any")
    for i in range(3):
        scs, plans, _ = scene_scenarios(spa, i)
        assert len({sc.start for sc in scs}) == 1
        assert len({tuple(route_aisles(p.path)) for p in plans}) == len(scs) >= 2
    # mixed: the even scenes are the default-start scenes of the same seed and settings, the odd ones start anywhere
    mixed = DatagenConfig("semantic", 8, seed=3, start="mixed", start_jitter_m=0.3, start_jitter_deg=20)
    jittered = DatagenConfig("semantic", 8, seed=3, start_jitter_m=0.3, start_jitter_deg=20)
    assert scene_scenarios(mixed, 2)[0] == scene_scenarios(jittered, 2)[0]
    odd = scene_scenarios(mixed, 3)[0][0].start
    assert math.hypot(odd.x, odd.y) > 0.3 + 1e-3 and [mixed.any_start(i) for i in range(4)] == [
        False,
        True,
        False,
        True,
    ]
    with pytest.raises(ValueError, match="start: .anywhere. is not one of"):
        DatagenConfig("semantic", 8, start="anywhere")
    with pytest.raises(ValueError, match="start: .any. draws the whole start pose"):
        DatagenConfig("semantic", 8, start="any", start_jitter_m=0.3)
    # Written and resumed like any dataset; the default leaves dataset.json as it was.
    out = tmp_path / "any"
    generate(DatagenConfig("spatial", 1, seed=3, sim=TINY_SIM, start="any"), out, progress=False)
    assert json.loads((out / "dataset.json").read_text())["start"] == "any"
    assert Dataset(out).stats()["supervisor_success"] == 1.0
    with pytest.raises(DatasetError, match="start: 'any' there, 'default' now"):
        generate(DatagenConfig("spatial", 1, seed=3, sim=TINY_SIM), out, progress=False)
    assert "start" not in DatagenConfig("spatial", 1).to_meta()
