"""Benchmarks: ``infravla bench NAME``. Each prints its figures; ``--json`` prints one JSON object.

Ratios and rates are measured within one run (the machines are shared and noisy).
"""
from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from infravla import floorplan as fp


def bench_sim(repeats: int = 30) -> dict:
    """Render time per view (ceiling: the per-step fast path and a full render; on-board) and
    supervisor planning time per scenario, over the semantic and spatial test sets."""
    from infravla.sim.world import Warehouse
    from infravla.supervisor.planner import plan
    from infravla.tasks import generators as gen

    world = Warehouse()
    sem, spa = gen.semantic_testset("test"), gen.spatial_testset("test")
    world.load(spa[10])
    rng = np.random.default_rng(0)
    poses = [(rng.uniform(-20, 20), rng.choice([-3.0, 3.0]), rng.uniform(-3, 3)) for _ in range(repeats)]

    def per_call(fn):
        ts = []
        for pose in poses:
            world.set_robot_pose(*pose)
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return statistics.median(ts)

    cctv = per_call(world.render_cctv) / len(fp.CAMERA_NAMES)
    cctv_full = per_call(world.render_cctv_full) / len(fp.CAMERA_NAMES)
    onboard = per_call(world.render_onboard)
    t0 = time.perf_counter()
    world.load(sem[0])
    load_s = time.perf_counter() - t0
    plan_ms = {}
    for name, scs in (("semantic", sem[:12]), ("spatial", spa[::6])):
        ts = []
        for sc in scs:
            t = time.perf_counter()
            plan(sc)
            ts.append(time.perf_counter() - t)
        plan_ms[name] = 1000 * statistics.median(ts)
    return {
        "cctv_size": world.config.cctv_size,
        "onboard_size": world.config.onboard_size,
        "render_ms_per_cctv_view": round(1000 * cctv, 3),
        "render_ms_per_cctv_view_full_pass": round(1000 * cctv_full, 3),
        "render_ms_onboard": round(1000 * onboard, 3),
        "scenario_load_ms": round(1000 * load_s, 2),
        "planning_ms_per_scenario_semantic": round(plan_ms["semantic"], 1),
        "planning_ms_per_scenario_spatial": round(plan_ms["spatial"], 1),
    }


def bench_datagen(workers: int = 2, scenes: int | None = None) -> dict:
    """Trajectories per minute with W workers on a small run of each task, and the projected time
    for the paper-size datasets (150 semantic scenes, 264 spatial scenes)."""
    from infravla.data.datagen import PAPER_SCENES, DatagenConfig, generate

    out = {"workers": workers}
    for task in ("semantic", "spatial"):
        n = scenes or (4 * workers if task == "semantic" else 3 * workers)
        tmp = Path(tempfile.mkdtemp(prefix=f"infravla-bench-{task}-"))
        try:
            t = time.perf_counter()
            s = generate(DatagenConfig(task, n, seed=12345), tmp, workers=workers, progress=False)
            dt = time.perf_counter() - t
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        per_min = s["trajectories"] / (dt / 60)
        traj_per_scene = s["trajectories"] / n
        out[f"{task}_scenes"] = n
        out[f"{task}_seconds"] = round(dt, 2)
        out[f"trajectories_per_minute_{task}"] = round(per_min, 1)
        out[f"projected_minutes_{task}"] = round(PAPER_SCENES[task] * traj_per_scene / per_min, 2)
    return out


BENCHES = {"sim": bench_sim, "datagen": bench_datagen}


def bench_visibility(scenes: int = 200) -> dict:
    """Measured with pybullet segmentation masks at the start pose of sampled training scenes:
    semantic, the target is not visible on board and covers >= 16 px in at least one ceiling view;
    spatial, the same for every blocker (its barrier and forklift together)."""
    from infravla.sim.world import Warehouse
    from infravla.tasks import generators as gen

    world = Warehouse()
    sem_ok, sem_px, spa_ok, spa_px = [], [], [], []
    for i in range(scenes):
        scs = gen.sample_semantic(999, i)
        world.load(scs[0])
        _, seg = world.render_cctv(segmentation=True)
        _, oseg = world.render_onboard(segmentation=True)
        for o in scs[0].objects:
            uid = world.bodies_labelled(f"object:{o.kind}")[0]
            px = int((seg == uid).sum(axis=(1, 2)).max())
            sem_px.append(px)
            sem_ok.append(px >= 16 and not (oseg == uid).any())
        start, goal, xs = gen.spatial_scene(gen.rng_for(999, i, stream=2))
        pattern = gen.PATTERNS[1 + i % 8]
        sc = gen.spatial_scenario(start, goal, pattern, xs, "vis", 999)
        world.load(sc)
        _, seg = world.render_cctv(segmentation=True)
        _, oseg = world.render_onboard(segmentation=True)
        for aisle in sc.blocked_aisles:
            uids = world.bodies_labelled(f"blocker:{aisle}")
            px = int(np.isin(seg, uids).sum(axis=(1, 2)).max())
            spa_px.append(px)
            spa_ok.append(px >= 16 and not np.isin(oseg, uids).any())
    return {
        "scenes": scenes,
        "semantic_target_ok_share": round(float(np.mean(sem_ok)), 4),
        "semantic_best_view_px_min": int(np.min(sem_px)),
        "semantic_best_view_px_median": float(np.median(sem_px)),
        "spatial_blocker_ok_share": round(float(np.mean(spa_ok)), 4),
        "spatial_best_view_px_min": int(np.min(spa_px)),
        "spatial_best_view_px_median": float(np.median(spa_px)),
    }


BENCHES["visibility"] = bench_visibility


def bench_policy(repeats: int = 30) -> dict:
    """Policy step latency (batch 1, CPU) with four CCTV views and without, in one run; one closed-loop
    decision step (render + policy + control); training steps per second at batch 30."""
    import torch

    from infravla.eval.rollout import EXECUTED_WAYPOINT, waypoint_to_command
    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.policy.inputs import PolicyRunner
    from infravla.policy.modeling_infravla import InfraVLAPolicy, waypoint_loss, wrap_lora
    from infravla.sim.env import WarehouseEnv
    from infravla.tasks import generators as gen

    torch.manual_seed(0)
    models = {k: InfraVLAPolicy(InfraVLAConfig(use_cctv=k)).eval() for k in (False, True)}
    ob = torch.zeros(1, 64, 64, 3, dtype=torch.uint8)
    goal, lang = torch.zeros(1, 5), torch.zeros(1, 384)
    cctv = torch.zeros(1, 4, 128, 128, 3, dtype=torch.uint8)
    lat = {False: [], True: []}
    with torch.no_grad():
        for _ in range(3):
            for k, m in models.items():
                m(ob, goal, lang, cctv if k else None)
        for _ in range(repeats):  # interleaved, so both see the same machine load
            for k, m in models.items():
                t = time.perf_counter()
                m(ob, goal, lang, cctv if k else None)
                lat[k].append(time.perf_counter() - t)
    no, yes = statistics.median(lat[False]), statistics.median(lat[True])
    env = WarehouseEnv("semantic")
    runner = PolicyRunner(models[True])
    obs, _ = env.reset(options={"scenario": gen.testset("semantic", "test")[0]})
    runner(obs)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        wp = runner(obs)
        v, w = waypoint_to_command(float(wp[EXECUTED_WAYPOINT - 1, 0]), float(wp[EXECUTED_WAYPOINT - 1, 1]), 5 / 3)
        obs, _, term, trunc, _ = env.step([max(v, 0.2), w])
        ts.append(time.perf_counter() - t)
        if term or trunc:
            obs, _ = env.reset(options={"scenario": gen.testset("semantic", "test")[0]})
    env.close()
    step_ms = 1000 * statistics.median(ts)
    pm = wrap_lora(InfraVLAPolicy(InfraVLAConfig()))
    opt = torch.optim.AdamW([p for p in pm.parameters() if p.requires_grad], lr=1e-4)
    b = 30
    x = (ob.expand(b, -1, -1, -1), goal.expand(b, -1), lang.expand(b, -1), cctv.expand(b, -1, -1, -1, -1))
    target = torch.zeros(b, 8, 4)
    t = time.perf_counter()
    n = 5
    for _ in range(n):
        loss = waypoint_loss(pm(*x), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    sps = n / (time.perf_counter() - t)
    return {
        "latency_ms_no_cctv": round(1000 * no, 2),
        "latency_ms_cctv": round(1000 * yes, 2),
        "latency_ratio_cctv": round(yes / no, 2),
        "decision_step_ms": round(step_ms, 2),
        "realtime_factor": round((1000 / 3) / step_ms, 1),
        "train_steps_per_s_batch30_lora_cctv": round(sps, 2),
        "torch_threads": torch.get_num_threads(),
    }


BENCHES["policy"] = bench_policy
