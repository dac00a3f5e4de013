"""Benchmarks: ``infravla bench NAME``. Each prints its figures; ``--json`` prints one JSON object.

Ratios and rates are measured within one run (the machines are shared and noisy). Each benchmark
imports what it measures inside its function, deliberately: importing this module (the CLI does) loads
none of torch, pybullet or Rerun.
"""

from __future__ import annotations

import datetime
import os
import platform
import shutil
import statistics
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from infravla import floorplan as fp


def machine() -> dict:
    """What a benchmark ran on: figures only compare within one machine (and, for ratios, one run)."""
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        mem_kb = next(
            int(x.split()[1]) for x in Path("/proc/meminfo").read_text().splitlines() if x.startswith("MemTotal")
        )
    except (OSError, StopIteration, ValueError):
        mem_kb = 0
    versions = {}
    for dist in ("torch", "pybullet", "onnxruntime", "rerun-sdk", "streamlit"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return {
        "cpu": cpu or platform.processor() or platform.machine(),
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "memory_gib": round(mem_kb / 2**20, 1),
        "gpu": "none used",
        "os": platform.platform(terse=True),
        "python": platform.python_version(),
        "versions": versions,
    }


def record(name: str, command: str, figures: dict) -> dict:
    """One benchmark run as saved by ``infravla bench NAME --out FILE``."""
    return {
        "bench": name,
        "command": command,
        "date": datetime.date.today().isoformat(),
        "machine": machine(),
        "figures": figures,
    }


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


def _datagen_run(task: str, n: int, workers: int, ray: str | None = None) -> tuple[float, dict]:
    from infravla.data.datagen import DatagenConfig, generate

    tmp = Path(tempfile.mkdtemp(prefix=f"infravla-bench-{task}-"))
    try:
        t = time.perf_counter()
        s = generate(DatagenConfig(task, n, seed=12345), tmp, workers=workers, progress=False, ray=ray)
        return time.perf_counter() - t, s
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_datagen(workers: int = 2, scenes: int | None = None, ray: str | None = None) -> dict:
    """Trajectories per minute with W workers on a small run of each task, and the projected time
    for the paper-size datasets (150 semantic scenes, 264 spatial scenes). With ``ray`` (an address or
    "local"), the same runs as Ray tasks beside the process pool, in one run: their throughput ratio and
    the seconds per scene on Ray (what docs/scale.md projects from)."""
    from infravla.data.datagen import PAPER_SCENES

    out = {"workers": workers}
    for task in ("semantic", "spatial"):
        n = scenes or (4 * workers if task == "semantic" else 3 * workers)
        dt, s = _datagen_run(task, n, workers)
        per_min = s["trajectories"] / (dt / 60)
        traj_per_scene = s["trajectories"] / n
        out[f"{task}_scenes"] = n
        out[f"{task}_seconds"] = round(dt, 2)
        out[f"trajectories_per_minute_{task}"] = round(per_min, 1)
        out[f"projected_minutes_{task}"] = round(PAPER_SCENES[task] * traj_per_scene / per_min, 2)
        if ray is not None:
            from infravla.scale import ray_cluster

            with ray_cluster(ray) as r:
                cpus = int(r.cluster_resources().get("CPU", 0))
                dt_ray, s_ray = _datagen_run(task, n, workers, ray=ray)
            out["ray_cpus"] = cpus
            out[f"ray_{task}_seconds"] = round(dt_ray, 2)
            out[f"ray_trajectories_per_minute_{task}"] = round(s_ray["trajectories"] / (dt_ray / 60), 1)
            out[f"ray_over_pool_throughput_{task}"] = round(dt / dt_ray, 3)
            out[f"ray_cpu_seconds_per_scene_{task}"] = round(dt_ray * cpus / n, 2)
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


def rollout_observations(env, n: int, scenario_index: int = 0, scenario=None) -> list:
    """Up to ``n`` observations of the supervisor driving a test scenario of ``env``'s task (or
    ``scenario``): what a policy sees in closed loop, where the robot is all that moves in the ceiling views."""
    from infravla.eval.rollout import PlanFollower, policy_command
    from infravla.tasks import generators as gen

    sc = scenario or gen.testset(env.task, "test")[scenario_index]
    obs, _ = env.reset(options={"scenario": sc})
    follower, stream = PlanFollower(sc), []
    for _ in range(n):
        stream.append(obs)
        wp = follower(obs)
        obs, _, term, trunc, _ = env.step(list(policy_command(wp)))
        if term or trunc:
            break
    return stream


def _forward_latency(models: dict, repeats: int) -> dict:
    """Median forward time (s) of each model at batch 1 with every view re-encoded, interleaved in one run
    so all see the same machine load."""
    import torch

    from infravla.policy.inputs import GOAL_FEATURES

    ob = torch.zeros(1, 64, 64, 3, dtype=torch.uint8)
    goal, lang = torch.zeros(1, GOAL_FEATURES), torch.zeros(1, 384)
    cctv = torch.zeros(1, 4, 128, 128, 3, dtype=torch.uint8)
    lat = {k: [] for k in models}
    with torch.no_grad():
        for _ in range(3):
            for k, m in models.items():
                m(ob, goal, lang, cctv if m.cfg.use_cctv else None)
        for _ in range(repeats):
            for k, m in models.items():
                t = time.perf_counter()
                m(ob, goal, lang, cctv if m.cfg.use_cctv else None)
                lat[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in lat.items()}


def _closed_loop_latency(runners: dict, stream: list) -> dict:
    """Median step time (s) of each runner along the observations of a real rollout (only the robot moves
    in the ceiling views, so the CCTV stem re-encodes just the cells around it: IncrementalStem, exact)."""
    lat = {k: [] for k in runners}
    for i, o in enumerate(stream):
        for k, r in runners.items():
            t = time.perf_counter()
            r(o)
            if i >= 3:
                lat[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in lat.items()}


def _decision_step_ms(env, make_act, repeats: int, scenario=None) -> float:
    """One closed-loop decision step (render + policy + control), median in ms. ``make_act()`` gives the
    policy as ``act(obs, step) -> waypoints`` for a fresh start of ``scenario`` (default: the first semantic
    test scenario), as a rollout does after each reset."""
    from infravla.eval.rollout import policy_command
    from infravla.tasks import generators as gen

    scenario = scenario or gen.testset("semantic", "test")[0]
    obs, _ = env.reset(options={"scenario": scenario})
    act = make_act()
    act(obs, 0)
    ts = []
    for t in range(1, repeats + 1):
        t0 = time.perf_counter()
        v, w = policy_command(act(obs, t))
        obs, _, term, trunc, _ = env.step([max(v, 0.2), w])
        ts.append(time.perf_counter() - t0)
        if term or trunc:
            obs, _ = env.reset(options={"scenario": scenario})
            act = make_act()
    return 1000 * statistics.median(ts)


def _train_steps_per_s(n: int = 5) -> tuple[float, float]:
    """Training steps per second at batch 30 with LoRA and CCTV: from images, and with frozen stems reading
    cached cell features (how the shipped runs train)."""
    import torch

    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.policy.inputs import GOAL_FEATURES
    from infravla.policy.modeling_infravla import InfraVLAPolicy, waypoint_loss, wrap_lora

    b = 30
    x = (
        torch.zeros(b, 64, 64, 3, dtype=torch.uint8),
        torch.zeros(b, GOAL_FEATURES),
        torch.zeros(b, 384),
        torch.zeros(b, 4, 128, 128, 3, dtype=torch.uint8),
    )
    target = torch.zeros(b, 8, 4)

    def rate(model, inputs) -> float:
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
        t = time.perf_counter()
        for _ in range(n):
            loss = waypoint_loss(model(*inputs), target)
            opt.zero_grad()
            loss.backward()
            opt.step()
        return n / (time.perf_counter() - t)

    sps = rate(wrap_lora(InfraVLAPolicy(InfraVLAConfig())), x)
    fm = InfraVLAPolicy(InfraVLAConfig(freeze_vision_stem=True))
    with torch.no_grad():
        f_ob = fm.onboard.stem(x[0], 1)
        f_cc = fm.cctv.stem(x[3].flatten(0, 1), fm.cfg.cctv_pool).view(b, 4, -1, f_ob.shape[-1])
    fm.freeze_stems()
    return sps, rate(wrap_lora(fm), (f_ob, x[1], x[2], f_cc))


def _onnx_latency(models: dict, repeats: int) -> dict:
    """Median step time (s) of each model exported to ONNX and run by onnxruntime at batch 1 (the whole
    forward pass: no incremental stem), or {} without the optional extra infravla[onnx]."""
    try:
        import onnxruntime
    except ImportError:
        return {}
    from infravla.policy.onnx import INPUTS, export_onnx

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, m in models.items():
            path = export_onnx(m, Path(tmp) / f"{k}.onnx")
            sess = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            feed = {
                i.name: np.zeros(i.shape, np.uint8 if i.name in ("onboard", "cctv") else np.float32)
                for i in sess.get_inputs()
            }
            assert set(feed) == set(INPUTS)
            for _ in range(3):
                sess.run(None, feed)
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                sess.run(None, feed)
                ts.append(time.perf_counter() - t)
            out[k] = statistics.median(ts)
    return out


def bench_given_policy(name: str, repeats: int = 30) -> dict:
    """Any policy (a checkpoint, ``module:factory``, a plugin, an ONNX file): its step time at batch 1
    along the observations of a real rollout of its task, and one closed-loop decision step (render +
    policy + control) in the simulator its spec asks for."""
    from infravla.eval.rollout import actor
    from infravla.policy.registry import load
    from infravla.sim.config import SimConfig
    from infravla.sim.env import WarehouseEnv, to_observation
    from infravla.tasks import generators as gen

    d = load(name)
    task = d.meta.get("task") or "semantic"
    spec = d.policy.spec
    env = WarehouseEnv(task, SimConfig.for_policy(spec))
    try:
        stream = rollout_observations(env, repeats + 3)
        sc = gen.testset(task, "test")[0]
        d.policy.reset(sc)
        ts = []
        for i, o in enumerate(stream):
            obs = to_observation(o, i, sc, env.config, spec.reads_cctv)
            t = time.perf_counter()
            d.policy.act(obs)
            if i >= 3:
                ts.append(time.perf_counter() - t)
        step_ms = _decision_step_ms(env, lambda: actor(d, env, sc), repeats, sc)
    finally:
        env.close()
    return {
        "policy": name,
        "task": task,
        "reads_cctv": bool(spec.reads_cctv),
        "step_ms": round(1000 * statistics.median(ts), 2),
        "step_ms_p90": round(1000 * float(np.percentile(ts, 90)), 2),
        "decision_step_ms": round(step_ms, 2),
        "realtime_factor": round((1000 / 3) / step_ms, 1),
    }


# The fast layout of bench policy and bench views, and the shipped checkpoint trained in it (issue 39).
FAST_LAYOUT = {"cctv_read_only": True, "cctv_readers": "instruction", "cctv_stem": "patch"}
FAST_CHECKPOINT = "semantic-stage1-fast"


def bench_policy(repeats: int = 30, checkpoint: str | None = None) -> dict:
    """Policy step latency (batch 1, CPU) with four CCTV views and without, interleaved in one run: along a
    real rollout (the closed-loop case, CCTV stem incremental) and with every view re-encoded; one
    closed-loop decision step (render + policy + control); training steps per second at batch 30. With
    ``checkpoint``, that policy's step instead (``bench_given_policy``)."""
    if checkpoint is not None:
        return bench_given_policy(checkpoint, repeats)
    import torch

    from infravla.policy.checkpoint import SHIPPED, load_policy
    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.policy.inputs import PolicyRunner
    from infravla.policy.modeling_infravla import InfraVLAPolicy
    from infravla.sim.env import WarehouseEnv

    torch.manual_seed(0)
    models = {k: InfraVLAPolicy(InfraVLAConfig(use_cctv=k)).eval() for k in (False, True)}
    full = _forward_latency(models, repeats)
    no, yes = full[False], full[True]
    env = WarehouseEnv("semantic")
    stream = rollout_observations(env, repeats + 3)
    # The Table VI layout with 16 tokens per view (pooled 4x4) runs beside them: the backbone's sequence
    # (354 tokens against 98 without CCTV) is most of the cost the default layout adds.
    runners = {k: PolicyRunner(m) for k, m in models.items()}
    runners["t16"] = PolicyRunner(InfraVLAPolicy(InfraVLAConfig(cctv_tokens_per_view=16)).eval())
    # Our read-only layout (cctv_read_only): the 256 CCTV tokens as every block's keys and values only.
    runners["ro"] = PolicyRunner(InfraVLAPolicy(InfraVLAConfig(cctv_read_only=True)).eval())
    # What else would cut the step, measured beside it: read-only with 16 tokens per view (a model change),
    # and the stem's batched variant (IncrementalStem.batch_views: other rounding than the release's).
    ro16 = InfraVLAPolicy(InfraVLAConfig(cctv_read_only=True, cctv_tokens_per_view=16)).eval()
    runners["ro16"] = PolicyRunner(ro16)
    runners["ro_batched"] = PolicyRunner(runners["ro"].model, batch_views=True)
    runners["ro16_batched"] = PolicyRunner(ro16, batch_views=True)
    # The layout that meets the target (issue 39): read-only, the CCTV branch's own patch stem, the goal and
    # instruction tokens the only readers; fresh, and as the shipped checkpoint trained in it.
    runners["fast"] = PolicyRunner(InfraVLAPolicy(InfraVLAConfig(**FAST_LAYOUT)).eval())
    if (SHIPPED / FAST_CHECKPOINT / "config.json").exists():
        runners["fast_shipped"] = PolicyRunner(load_policy(FAST_CHECKPOINT)[0])
    cl = _closed_loop_latency(runners, stream)
    no_cl, yes_cl, t16_cl, ro_cl = (cl[k] for k in (False, True, "t16", "ro"))
    levers = {
        "read_only_16_tokens_per_view": cl["ro16"],
        "read_only_batched_stem": cl["ro_batched"],
        "read_only_16_tokens_per_view_batched_stem": cl["ro16_batched"],
    }
    runner = PolicyRunner(models[True])
    step_ms = _decision_step_ms(env, lambda: lambda obs, t: runner(obs), repeats)
    env.close()
    sps, sps_frozen = _train_steps_per_s()
    onnx = _onnx_latency(models, repeats)
    onnx_figures = (
        {
            "onnx_latency_ms_no_cctv": round(1000 * onnx[False], 2),
            "onnx_latency_ms_cctv": round(1000 * onnx[True], 2),
            "onnx_latency_ratio_cctv": round(onnx[True] / onnx[False], 2),
            # the exported CCTV step against torch's closed-loop step without CCTV (the latency target's ratio)
            "onnx_cctv_over_torch_no_cctv": round(onnx[True] / no_cl, 2),
        }
        if onnx
        else {}
    )
    return {
        "latency_ms_no_cctv": round(1000 * no_cl, 2),
        "latency_ms_cctv": round(1000 * yes_cl, 2),
        "latency_ratio_cctv": round(yes_cl / no_cl, 2),
        "latency_ms_cctv_16_tokens_per_view": round(1000 * t16_cl, 2),
        "latency_ratio_cctv_16_tokens_per_view": round(t16_cl / no_cl, 2),
        "latency_ms_cctv_read_only": round(1000 * ro_cl, 2),
        "latency_ratio_cctv_read_only": round(ro_cl / no_cl, 2),
        **{
            f"latency_{unit}_cctv_{k}": round(1000 * v, 2) if unit == "ms" else round(v / no_cl, 2)
            for k, v in levers.items()
            for unit in ("ms", "ratio")
        },
        **{
            f"latency_{unit}_cctv_{name}": round(1000 * cl[k], 2) if unit == "ms" else round(cl[k] / no_cl, 2)
            for k, name in (("fast", "fast_layout"), ("fast_shipped", FAST_CHECKPOINT.replace("-", "_")))
            if k in cl
            for unit in ("ms", "ratio")
        },
        "latency_ms_cctv_all_views_reencoded": round(1000 * yes, 2),
        "latency_ratio_cctv_all_views_reencoded": round(yes / no, 2),
        "decision_step_ms": round(step_ms, 2),
        "realtime_factor": round((1000 / 3) / step_ms, 1),
        "train_steps_per_s_batch30_lora_cctv": round(sps, 2),
        "train_steps_per_s_batch30_lora_cctv_frozen_stems": round(sps_frozen, 2),
        **onnx_figures,
        "torch_threads": torch.get_num_threads(),
    }


BENCHES["policy"] = bench_policy

VIEW_COUNTS = (4, 8, 16)


def paper_hall_with_cameras(n: int, folder) -> str:
    """A facility file: the paper's hall with ``n`` ceiling cameras (4, 8 or 16): its four corner cameras,
    then cameras on the long walls at the paper's height, evenly along the hall, each looking across it at
    the aisle on the far side. Returns the file's path (the facility's name is ``paper-N``)."""
    import json
    from pathlib import Path

    from infravla import floorplan as fp

    doc = fp.PAPER.to_dict()
    doc["name"] = f"paper-{n}"
    extra = n - len(fp.PAPER.cameras)
    per_wall = extra // 2
    for k in range(extra):
        side, i = k % 2, k // 2
        x = fp.X_MIN + (i + 1) * fp.HALL_LENGTH / (per_wall + 1)
        y = fp.Y_MAX - 0.3 if side == 0 else fp.Y_MIN + 0.3
        doc["cameras"].append(
            {
                "name": f"C{k + 1}",
                "eye": [x, y, 7.89],
                "target": [x, -y * 0.45, 0.0],
                "fov_deg": 50.0,
                "resolution": 128,
            }
        )
    path = Path(folder) / f"paper-{n}.json"
    path.write_text(json.dumps(doc))
    return str(path)


# bench_views' layouts: the policy config's switches, or (a name ending in _batched_stem) the layout whose
# model runs with the stem's batched variant
VIEW_LAYOUTS = {
    "paper": {"cctv_read_only": False},
    "read_only": {"cctv_read_only": True},
    "read_only_batched_stem": "read_only",
    "read_only_query_readers": {"cctv_read_only": True, "cctv_readers": "query"},
    "read_only_instruction_readers": {"cctv_read_only": True, "cctv_readers": "instruction"},
    "read_only_instruction_readers_batched_stem": "read_only_instruction_readers",
    "fast": FAST_LAYOUT,  # read-only, instruction readers, the CCTV branch's own patch stem
}


def bench_views(repeats: int = 30) -> dict:
    """Policy step latency against the number of ceiling views (issue 41): fresh InfraVLA models reading 4,
    8 and 16 views, in the paper's token layout and with read-only CCTV tokens, beside the model without
    CCTV, interleaved in one run along the same rollout in the paper's hall (cameras added on its long
    walls: ``paper_hall_with_cameras``), batch 1 on the CPU, CCTV stems incremental as in closed loop."""
    import torch

    from infravla.policy.configuration_infravla import InfraVLAConfig
    from infravla.policy.inputs import PolicyRunner
    from infravla.policy.modeling_infravla import InfraVLAPolicy
    from infravla.sim.env import WarehouseEnv
    from infravla.tasks import generators as gen
    from infravla.tasks.scenario import Scenario

    torch.manual_seed(0)
    base = gen.testset("semantic", "test")[0]
    streams = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in VIEW_COUNTS:
            sc = base if n == 4 else Scenario.from_dict({**base.to_dict(), "facility": paper_hall_with_cameras(n, tmp)})
            env = WarehouseEnv("semantic")
            streams[n] = rollout_observations(env, repeats + 3, scenario=sc)
            env.close()
    length = min(len(v) for v in streams.values())
    runners = {(0, "none"): PolicyRunner(InfraVLAPolicy(InfraVLAConfig(use_cctv=False)).eval())}
    for n in VIEW_COUNTS:
        for layout, extra in VIEW_LAYOUTS.items():
            if layout.endswith("_batched_stem"):
                # the stem's batched variant, every changed view in one convolution per layer
                # (IncrementalStem.batch_views; it rounds differently from the release, so it is not the default)
                runners[(n, layout)] = PolicyRunner(runners[(n, extra)].model, batch_views=True)
            else:
                runners[(n, layout)] = PolicyRunner(InfraVLAPolicy(InfraVLAConfig(n_cctv=n, **extra)).eval())
    lat = {k: [] for k in runners}
    with torch.no_grad():
        for i in range(length):
            for (n, layout), r in runners.items():
                t = time.perf_counter()
                r(streams[n or 4][i])
                if i >= 3:
                    lat[(n, layout)].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in lat.items()}
    none = med[(0, "none")]
    figures = {"latency_ms_0_views": round(1000 * none, 2)}
    for n in VIEW_COUNTS:
        for layout in VIEW_LAYOUTS:
            figures[f"latency_ms_{n}_views_{layout}"] = round(1000 * med[(n, layout)], 2)
            figures[f"latency_ratio_{n}_views_{layout}"] = round(med[(n, layout)] / none, 2)
    figures["steps_timed"] = length - 3
    figures["torch_threads"] = torch.get_num_threads()
    return figures


BENCHES["views"] = bench_views


def bench_probes(task: str | None = None, checkpoint: str | None = None) -> dict:
    """Attribution time per frame, the swap probe over the task's probe set, and the whole verdict.

    On ``checkpoint`` (any policy) or a shipped checkpoint of ``task`` (default semantic). Attribution is
    integrated gradients over the tokens for an InfraVLA checkpoint, over the ceiling-view pixels for
    another differentiable policy, and occlusion for a black box (as ``infravla probe`` does).
    """
    from infravla.data.store import Dataset
    from infravla.policy.agent import InfraVLAAgent
    from infravla.policy.checkpoint import SHIPPED
    from infravla.policy.registry import load
    from infravla.probes.attribution import attribute
    from infravla.probes.counterfactual import dataset_sim, frame_observation, swap_probe
    from infravla.probes.pixels import pixel_attribution
    from infravla.probes.run import probe_set, run_probes
    from infravla.tasks.scenario import Scenario

    if checkpoint is None:
        task = task or "semantic"
        checkpoint = next(n for n in (f"{task}-stage1", f"{task}-stage2") if (SHIPPED / n / "config.json").exists())
    d = load(checkpoint)
    task = task or d.meta.get("task") or "semantic"
    t = time.perf_counter()
    root = probe_set(task, progress=False)
    t_set = time.perf_counter() - t
    ds = Dataset(root)
    sim = dataset_sim(ds)
    agent = d.policy if isinstance(d.policy, InfraVLAAgent) else None
    method = (
        "tokens" if agent is not None else ("integrated_gradients" if d.policy.spec.differentiable else "occlusion")
    )
    times = []
    for k in np.flatnonzero(ds.snippet)[:5]:
        f = ds[int(k)]
        obs = frame_observation(f, Scenario.from_json(f["scenario"]), sim)
        t = time.perf_counter()
        if agent is not None:
            attribute(agent.model, *agent.features([obs]))
        else:
            pixel_attribution(d, obs)
        times.append(time.perf_counter() - t)
    t = time.perf_counter()
    swap = swap_probe(d, ds)
    swap_s = time.perf_counter() - t
    t = time.perf_counter()
    run_probes(checkpoint, task, progress=False)
    probe_s = time.perf_counter() - t
    return {
        "task": task,
        "checkpoint": str(checkpoint),
        "attribution": method,
        "attribution_s_per_frame": round(float(np.median(times[1:] or times)), 3),
        "swap_probe_s": round(swap_s, 2),
        "swap_probe_pairs": swap["n_pairs"],
        "swap_probe_steps": swap["steps"],
        "probe_end_to_end_s": round(probe_s, 2),
        "probe_set_first_use_s": round(t_set, 2),
        "targets": "attribution <= 1 s/frame, swap probe <= 60 s, infravla probe <= 120 s",
    }


BENCHES["probes"] = bench_probes


RSS_GROWTH_BOUND_MB = 64  # the app process after its first rollout, over the next 19 (measured: 24 MB)


def bench_workbench(rollouts: int = 20, steps: int = 60, checkpoint: str | None = None) -> dict:
    """The workbench's rollout path (the same RolloutJob, recorder and live viewer the app uses, without
    the browser): time from "Run" to the first frame flushed to the viewer's server, a 60-step rollout
    streamed with all four ceiling views, and memory over 20 rollouts in a row.

    Memory: the process that runs the rollouts (the Streamlit server, in the app) and the Rerun server
    (``--server-memory-limit``, 512 MiB by default), sampled after every rollout. Spatial scenarios, so
    that every rollout runs its full 60 steps (the goal is 45 m away).
    """
    import gc

    from infravla.policy import language
    from infravla.policy.registry import load
    from infravla.tasks import generators as gen
    from infravla.viz.jobs import EnvPool, RolloutJob, RunSpec
    from infravla.viz.processes import rss_mb
    from infravla.viz.viewer import DEFAULT_MEMORY_LIMIT, LiveViewer

    tmp = Path(tempfile.mkdtemp(prefix="infravla-bench-wb-"))
    viewer = LiveViewer()
    try:
        checkpoint = checkpoint or "spatial-stage1"
        model = load(checkpoint)
        task = model.meta.get("task") or "spatial"
        scenarios = gen.testset(task, "test")
        language.embed([s.instruction for s in scenarios if s.instruction])  # the app loads these with the checkpoint
        pool = EnvPool()
        spec = model.policy.spec
        pool.warm(task, spec.cctv_size, spec.onboard_size)  # the app's pool is warm after its first rollout

        def run(sc, n):
            job = RolloutJob(
                [RunSpec("bench", model, sc, save=tmp / "run.rrd", live_uri=viewer.uri)], max_steps=n, pool=pool
            ).start()
            job.wait()
            st = job.states[0]
            if st.error:
                raise RuntimeError(st.error)
            return st

        first = [run(scenarios[i], 3).first_frame_s for i in range(3)]
        long_runs = []
        rss, viewer_rss = [rss_mb()], [viewer.rss_mb()]
        for i in range(rollouts):
            st = run(scenarios[i % len(scenarios)], steps)
            long_runs.append((st.record.steps, st.seconds))
            gc.collect()
            rss.append(rss_mb())
            viewer_rss.append(viewer.rss_mb())
        full = [s for n, s in long_runs if n == steps]
        return {
            "checkpoint": checkpoint,
            "first_frame_s": round(float(np.median(first)), 3),
            "rollout_60_s": round(float(np.median(full)), 2) if full and steps == 60 else None,
            "rollout_steps_s": round(float(np.median([s / n for n, s in long_runs])), 4),
            "rollouts_of_full_length": len(full),
            "rollouts": rollouts,
            "rss_mb_after_first": round(rss[1], 1),
            "rss_mb_after_last": round(rss[-1], 1),
            "rss_growth_mb_after_first": round(rss[-1] - rss[1], 1),
            "rss_mb_max": round(max(rss), 1),
            "viewer_rss_mb_max": round(max(viewer_rss), 1),
            "viewer_memory_limit": DEFAULT_MEMORY_LIMIT,
            "rss_growth_bound_mb": RSS_GROWTH_BOUND_MB,
            "memory_within_bound": bool(rss[-1] - rss[1] <= RSS_GROWTH_BOUND_MB),
            "targets": f"first frame <= 2 s, 60-step rollout <= 10 s, app growth over {rollouts} rollouts <= {RSS_GROWTH_BOUND_MB} MB",
        }
    finally:
        viewer.close()
        shutil.rmtree(tmp, ignore_errors=True)


BENCHES["workbench"] = bench_workbench


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Two JPEG frames of one picture: at most a few pixels apart by more than the codec's noise, so that
    a robot marker moving a few pixels counts as a change."""
    return int(np.count_nonzero(np.abs(a.astype(np.int16) - b).max(axis=2) > 32)) <= 4


def bench_workbench_browser(rollouts: int = 2, settle_s: float = 6.0, timeout_s: float = 240.0) -> dict:
    """The workbench as a user meets it, in headless Chromium on this machine (software WebGL): the app
    started as the README says, the Rollout page opened and, once its embedded viewer has drawn the
    scenario's preview (``viewer_ready_s`` after the page was opened), Run pressed ``rollouts`` times; the
    first one is cold: the app has not run a rollout yet. Per run, from the click:

    - ``first_image_s``: until the embedded viewer first draws the rollout's camera frames (a frame of the
      viewer that differs from the one before the click and shows the scene's colours);
    - ``done_s``: until the page lists the finished rollout (its outcome is shown at the same rerun);
    - ``viewer_lag_s``: how long after that the viewer's picture keeps changing, i.e. how far behind the
      rollout the viewer has fallen by its end (its latency at the last step);
    - requests that left the machine (none expected).

    The frames are the browser's screencast, stamped with the time each was drawn: taking screenshots
    instead makes a page that draws with the CPU draw extra frames, which slowed it by seconds.
    """
    import subprocess

    import cv2

    from infravla.errors import UserError
    from infravla.viz.browser import APP, Browser, chromium, colour_share, crop, drawn, start_workbench, wait_http
    from infravla.viz.processes import free_port

    if not APP.exists():
        raise UserError(f"bench workbench-browser runs the app of a repository clone; {APP} is missing")
    if chromium() is None:
        raise UserError("bench workbench-browser needs chromium (apt-get install -y chromium)")
    tmp = Path(tempfile.mkdtemp(prefix="infravla-bench-browser-"))
    port, cdp = free_port(), free_port()
    proc = start_workbench(port, tmp / "recordings", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    browser = None
    runs = []
    toolbar = 32  # the viewer's top bar: its latency counter changes without any new data

    def view(image, rect: dict, scale: float = 1.0):
        return crop(image, rect, scale)[int(toolbar * scale) :]

    try:
        wait_http(f"http://127.0.0.1:{port}/_stcore/health", 90, "the workbench")
        browser = Browser(cdp)
        browser.send("Page.enable")
        browser.watch_network()
        t_open = time.perf_counter()
        browser.send("Page.navigate", url=f"http://127.0.0.1:{port}/")
        browser.wait_js("document.body && document.body.innerText.includes('InfraVLA Workbench')", 90, "the app")
        page_s = time.perf_counter() - t_open
        browser.click("label", "Rollout", prefix=True)
        run_button = browser.find_js("button", "Run", enabled=True)
        browser.wait_js("Boolean(document.querySelector('iframe'))", 60, "the embedded viewer")
        deadline = time.perf_counter() + 120
        rect = {"x": 0, "y": 0, "width": 0, "height": 0}  # until the viewer's frame is laid out
        while True:  # until the viewer draws the scenario's preview, as a user sees it before pressing Run
            rect = browser.viewer_rect() or rect
            shot = view(browser.screenshot(), rect)
            if drawn(shot) and colour_share(shot) > 0.01:
                break
            if time.perf_counter() > deadline:
                raise TimeoutError("the embedded viewer drew no preview of the scenario within 120 s")
            time.sleep(0.3)
        ready_s = time.perf_counter() - t_open
        if os.environ.get("INFRAVLA_BENCH_SHOTS"):  # what the viewer showed before the first Run
            cv2.imwrite(os.path.join(os.environ["INFRAVLA_BENCH_SHOTS"], "preview.png"), shot)
        runs_js = "Number((document.body.innerText.match(/Earlier rollouts \\((\\d+)\\)/) || [0, 0])[1])"
        for i in range(rollouts):
            browser.wait_js(f"Boolean({run_button})", 120, "Run")
            rect = browser.viewer_rect() or rect
            # the viewer idle on what it shows (the preview, or the last run), as before a user's click: its
            # picture unchanged for 2 s (at most 30 s of waiting)
            still, last_shot, t_end = time.perf_counter(), None, time.perf_counter() + 30
            while time.perf_counter() - still < 2.0 and time.perf_counter() < t_end:
                shot = view(browser.screenshot(), rect)
                if last_shot is None or shot.shape != last_shot.shape or not _same(shot, last_shot):
                    still, last_shot = time.perf_counter(), shot
                time.sleep(0.5)
            n_before = browser.js(runs_js)
            browser.start_screencast()
            time.sleep(1.0)
            shots = browser.frames()  # the frame on show before the click, at the screencast's scale
            if not shots:
                raise RuntimeError("the browser sent no screencast frame")
            before = view(shots[-1][1], rect, shots[-1][2])
            browser.js(f"{run_button}.click()")
            t0 = time.time()  # screencast frames are stamped in wall-clock seconds
            first = done = None
            last, last_change = before, None
            while time.time() < t0 + timeout_s:
                for stamp, image, scale in browser.frames():
                    img = view(image, rect, scale)
                    if img.shape == last.shape and _same(img, last):
                        continue
                    last, last_change = img, stamp - t0
                    if first is None and not (img.shape == before.shape and _same(img, before)):
                        if colour_share(img) > 0.01:
                            first = stamp - t0
                now = time.time() - t0
                if done is None and browser.js(runs_js) > n_before:  # the history lists the finished run
                    done = now
                if done is not None and now - max(last_change or 0.0, done) > settle_s:
                    break
                time.sleep(0.2)
            browser.stop_screencast()
            steps = browser.js("((document.body.innerText.match(/after (\\d+) steps/) || [])[1]) || null")
            runs.append(
                {
                    "first_image_s": None if first is None else round(first, 2),
                    "done_s": None if done is None else round(done, 2),
                    "viewer_lag_s": None
                    if done is None or last_change is None
                    else round(max(0.0, last_change - done), 2),
                    "steps": int(steps) if steps else None,
                }
            )
        away = browser.off_machine()
    finally:
        if browser is not None:
            browser.close()
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(tmp, ignore_errors=True)
    warm = runs[1:] or runs
    return {
        "renderer": "headless Chromium with software WebGL (SwiftShader)",
        "page_load_s": round(page_s, 2),
        "viewer_ready_s": round(ready_s, 2),
        "runs": runs,
        "first_image_s_cold": runs[0]["first_image_s"],
        "first_image_s_warm": warm[-1]["first_image_s"],
        "viewer_lag_s_warm": warm[-1]["viewer_lag_s"],
        "requests_off_machine": away,
        "targets": "first image <= 3 s (cold and warm), viewer latency <= 2 s, no request off the machine",
    }


BENCHES["workbench-browser"] = bench_workbench_browser
