"""docs/benchmarks.md from the saved runs of ``infravla bench NAME --out docs/results/bench/NAME.json``.

scripts/build_results.py writes and checks the page with the results page. Every figure a run printed is
shown; BENCHES below says, per benchmark, what it measures and which figures have a target (a target
is met or not by the saved figure, nothing is typed in by hand). To refresh a benchmark, rerun its
command on the otherwise idle machine and rebuild: the page names that machine.
"""

from __future__ import annotations

import json
import math
import operator
from dataclasses import dataclass, field
from pathlib import Path

BENCH_DIR_NAME = "bench"
OPS = {"<=": operator.le, ">=": operator.ge, "==": operator.eq}


@dataclass(frozen=True)
class Target:
    figure: str  # a key of the run's figures
    op: str  # "<=", ">=" or "=="
    bound: object
    why: str = ""  # where the target comes from


@dataclass(frozen=True)
class Bench:
    name: str
    title: str
    measures: str  # what a figure means, for someone about to read the table
    targets: tuple[Target, ...] = field(default=())


BENCHES = (
    Bench(
        "sim",
        "Simulator and supervisor",
        "Render time per ceiling view on the per-step path (only what the moving robot changes is redrawn) "
        "and as a full pass, the on-board view, loading a scenario, and the A* supervisor's planning time "
        "per test scenario of each task.",
    ),
    Bench(
        "datagen",
        "Data generation",
        "Trajectories per minute with `--workers W` on a small run of each task, and the minutes it "
        "projects for the paper-size datasets (150 semantic, 264 spatial scenes). The small runs include "
        "the workers' start-up, so the projections are conservative. With `--ray`, the same runs as Ray "
        "tasks on a Ray started on this machine, in the same run: throughput against the process pool, "
        "and the CPU-seconds one scene costs, from which the projection below is computed.",
        (
            Target("ray_over_pool_throughput_semantic", ">=", 0.8, "issue 40: Ray keeps 0.8 of the pool's throughput"),
            Target("ray_over_pool_throughput_spatial", ">=", 0.8, "issue 40"),
        ),
    ),
    Bench(
        "visibility",
        "Can the ceiling cameras see what matters?",
        "At the start pose of 200 sampled training scenes, with pybullet's segmentation masks: the semantic "
        "target is hidden from the on-board camera and covers at least 16 px in some ceiling view; the "
        "same for every spatial blocker.",
        (
            Target("semantic_target_ok_share", "==", 1.0, "the task needs the ceiling views"),
            Target("spatial_blocker_ok_share", "==", 1.0, "the task needs the ceiling views"),
        ),
    ),
    Bench(
        "policy",
        "Policy step latency",
        "Batch 1 on the CPU, with four ceiling views and without, interleaved in one run along the "
        "observations of a real rollout (the closed-loop case: the CCTV stem recomputes only what the "
        "moving robot's pixels reach). Beside the paper's layout: 16 tokens per view (Table VI), the "
        "read-only CCTV tokens (`policy.cctv_read_only`), two further levers, the fast layout (read-only, "
        "the goal and instruction tokens the only readers, the CCTV branch's own patch stem "
        "`policy.cctv_stem`; fresh, and the shipped `semantic-stage1-fast`), every view re-encoded, and "
        "the exported ONNX file run by onnxruntime. Also one closed-loop decision step (render, policy, "
        "control) and training steps per second at batch 30. `python scripts/latency_breakdown.py` splits "
        "the step into its parts.",
        (
            Target("latency_ratio_cctv", "<=", 1.5, "issue 39: four views cost at most 1.5x the step without"),
            Target("latency_ratio_cctv_read_only", "<=", 1.5, "the same target for the read-only layout"),
            Target(
                "latency_ratio_cctv_fast_layout",
                "<=",
                1.5,
                "the same target: read-only, instruction readers, the CCTV branch's own patch stem",
            ),
            Target(
                "latency_ratio_cctv_semantic_stage1_fast",
                "<=",
                1.5,
                "the same target: the shipped checkpoint trained in that layout",
            ),
            Target("onnx_latency_ratio_cctv", "<=", 1.5, "the same target within ONNX"),
            Target("realtime_factor", ">=", 10, "a decision step at least 10x faster than real time"),
        ),
    ),
    Bench(
        "views",
        "Policy step against the number of ceiling cameras",
        "Fresh InfraVLA models reading 4, 8 and 16 ceiling views, in the paper's token layout and with "
        "read-only CCTV tokens (`policy.cctv_read_only`), the latter also with only some tokens reading them "
        "(`policy.cctv_readers`: `query`, the goal, instruction and action tokens; `instruction`, the goal "
        "and instruction tokens; `fast`, instruction readers and the CCTV branch's own patch stem), beside "
        "the model without CCTV (0 views), interleaved in one run along the "
        "same rollout: batch 1 on the CPU, CCTV stems incremental as in closed loop (`batched_stem`: the "
        "stem's batched variant, which rounds differently). The 8- and 16-camera halls are the paper's with "
        "cameras added on its long walls (`infravla.bench.paper_hall_with_cameras`). The paper: inference "
        "time doubles with four added views and grows with their number.",
        (
            Target(
                "latency_ratio_16_views_read_only", "<=", 2.0, "issue 41: 16 views at most 2x the step without CCTV"
            ),
            Target(
                "latency_ratio_16_views_read_only_instruction_readers",
                "<=",
                2.0,
                "the same target, the goal and instruction tokens reading the views",
            ),
            Target(
                "latency_ratio_16_views_fast",
                "<=",
                2.0,
                "the same target, the fast layout (instruction readers and the CCTV branch's own patch stem)",
            ),
        ),
    ),
    Bench(
        "probes",
        "Shortcut probes",
        "Integrated-gradients attribution per frame, the counterfactual swap probe over the task's probe "
        "set, and `infravla probe` end to end (the probe set is generated on first use and cached).",
        (
            Target("attribution_s_per_frame", "<=", 1.0),
            Target("swap_probe_s", "<=", 60),
            Target("probe_end_to_end_s", "<=", 120),
        ),
    ),
    Bench(
        "workbench",
        "The workbench's rollout path",
        "The background job, recorder and live Rerun server the app uses, without a browser, on "
        "`spatial-stage1`: from Run to the first frame flushed to the viewer's server, a 60-step rollout "
        "with the four ceiling views streamed and saved, and the app process's memory over 20 rollouts in "
        "a row (the Rerun server's buffer is capped).",
        (
            Target("first_frame_s", "<=", 2.0),
            Target("rollout_60_s", "<=", 10.0),
            Target("rss_growth_mb_after_first", "<=", 64, "the stated bound"),
        ),
    ),
    Bench(
        "workbench-browser",
        "The workbench in a browser",
        "Headless Chromium with software WebGL: the app started as the README says, its Rollout page "
        "opened, and once the viewer has drawn the scenario's preview and gone idle, Run pressed twice (the "
        "first time cold: the app's first rollout). From the click to the embedded viewer's first camera "
        "image (the browser's own screencast frames, stamped when drawn), to the listed outcome, how long "
        "the viewer's picture keeps changing after that (its lag at the rollout's end), and every request "
        "that left the machine. The viewer draws with the CPU here, so it competes with the rollout for "
        "the two cores. What limits the lag is that software rendering: the browser composites every "
        "frame of the viewer and of the page on those cores. Over 14 rollouts of this benchmark the warm "
        "lag spread over 0.8-3.0 s and the cold one over 2.8-4.3 s "
        "(docs/notebook/2026-12-21-viewer-own-process.md).",
        (
            Target("first_image_s_cold", "<=", 3.0, "issue 37"),
            Target("first_image_s_warm", "<=", 3.0, "issue 37"),
            Target("viewer_lag_s_warm", "<=", 2.0, "issue 37"),
            Target("requests_off_machine", "==", [], "the workbench sends no traffic off the machine"),
        ),
    ),
)


def _value(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (list, dict)):
        return "none" if not v else f"`{json.dumps(v)}`"
    return "-" if v is None else str(v)


def _target_cell(t: Target | None, v) -> str:
    if t is None:
        return ""
    bound = "none" if t.bound == [] else t.bound
    met = v is not None and OPS[t.op](v, t.bound)
    return f"{t.op} {bound}: **{'met' if met else 'not met'}**" + (f" ({t.why})" if t.why else "")


def _machine_md(m: dict) -> str:
    versions = ", ".join(f"{k} {v}" for k, v in m.get("versions", {}).items())
    return (
        f"{m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, GPU: {m['gpu']}; {m['os']}, "
        f"Python {m['python']}; {versions}"
    )


PAPER_SCENES = {"semantic": 150, "spatial": 264}
PROJECTED_CPUS = (2, 8, 32, 128, 512)


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.1f} min"


def _projection(f: dict) -> list[str]:
    """Time to generate the paper-size and ten-times-larger datasets on C CPUs (Ray tasks), from the
    measured CPU-seconds per scene: scenes are independent, one per task, so C CPUs take ceil(scenes / C)
    rounds of one scene each, as long as the driver keeps up with writing the files (about 3 MB per
    scene)."""
    if not all(f"ray_cpu_seconds_per_scene_{t}" in f for t in PAPER_SCENES):
        return []
    head = " | ".join(f"{c} CPUs" for c in PROJECTED_CPUS)
    out = [
        "",
        "Projected time on a Ray cluster of C CPUs like this machine's, from the measured CPU-seconds per scene: "
        "ceil(scenes / C) rounds of one scene per CPU, Ray's own start and the driver's writing left out:",
        "",
        f"| dataset | scenes | {head} |",
        "|---|---|" + "---|" * len(PROJECTED_CPUS),
    ]
    for task, n in PAPER_SCENES.items():
        per = f[f"ray_cpu_seconds_per_scene_{task}"]
        for label, scenes in (("paper size", n), ("ten times", 10 * n)):
            cells = " | ".join(_duration(math.ceil(scenes / c) * per) for c in PROJECTED_CPUS)
            out.append(f"| {task}, {label} | {scenes} | {cells} |")
    return out


def _views_chart(f: dict) -> list[str]:
    """The step time against the number of views as a chart (Mermaid, drawn where the page is read)."""
    counts = [0] + [n for n in (4, 8, 16) if f"latency_ms_{n}_views_paper" in f]
    line = lambda layout: [f["latency_ms_0_views"]] + [f[f"latency_ms_{n}_views_{layout}"] for n in counts[1:]]  # noqa: E731
    top = max(line("paper") + [2 * f["latency_ms_0_views"]])
    return [
        "",
        "Step time (ms) against the number of ceiling views: the paper's layout, read-only tokens, read-only",
        "tokens read by the goal and instruction tokens alone, the same with the CCTV branch's own patch stem",
        "(`fast`), and the target (twice the step without CCTV):",
        "",
        "```mermaid",
        "xychart-beta",
        '    x-axis "ceiling views" [' + ", ".join(map(str, counts)) + "]",
        f'    y-axis "ms per step" 0 --> {math.ceil(top * 1.1)}',
        "    line [" + ", ".join(str(v) for v in line("paper")) + "]",
        "    line [" + ", ".join(str(v) for v in line("read_only")) + "]",
        *(
            ["    line [" + ", ".join(str(v) for v in line("read_only_instruction_readers")) + "]"]
            if "latency_ms_4_views_read_only_instruction_readers" in f
            else []
        ),
        *(["    line [" + ", ".join(str(v) for v in line("fast")) + "]"] if "latency_ms_4_views_fast" in f else []),
        "    line [" + ", ".join(str(round(2 * f["latency_ms_0_views"], 2)) for _ in counts) + "]",
        "```",
    ]


def build(results_dir: Path) -> str:
    """The page's text. A benchmark without a saved run is listed as not run."""
    runs = {}
    for b in BENCHES:
        path = results_dir / BENCH_DIR_NAME / f"{b.name}.json"
        runs[b.name] = json.loads(path.read_text()) if path.exists() else None
    lines = [
        "# Benchmarks",
        "",
        "<!-- generated by python scripts/build_results.py --write from docs/results/bench/*.json; do not edit -->",
        "",
        "Each table is one saved run of `infravla bench NAME --out docs/results/bench/NAME.json`, on the",
        "machine it names; rerun the command and `python scripts/build_results.py --write` to refresh one.",
        "Times are medians; ratios are taken within one run, because the machines are shared and noisy. A",
        "target is judged on the saved figure.",
        "",
    ]
    machines = {json.dumps(r["machine"], sort_keys=True) for r in runs.values() if r}
    if len(machines) == 1:
        lines += [f"All runs: {_machine_md(json.loads(machines.pop()))}.", ""]
    for b in BENCHES:
        r = runs[b.name]
        lines += [f"## {b.title} (`{b.name}`)", "", b.measures, ""]
        if r is None:
            lines += ["Not run yet.", ""]
            continue
        targets = {t.figure: t for t in b.targets}
        lines += [f"`{r['command']}` on {r['date']}.", ""]
        if len(machines) > 1:
            lines += [f"Machine: {_machine_md(r['machine'])}.", ""]
        lines += ["| figure | value | target |", "|---|---|---|"]
        for key, v in r["figures"].items():
            if key == "targets":  # the bench's own wording of its targets; the column says it per figure
                continue
            lines.append(f"| `{key}` | {_value(v)} | {_target_cell(targets.get(key), v)} |")
        if b.name == "datagen":
            lines += _projection(r["figures"])
        if b.name == "views":
            lines += _views_chart(r["figures"])
        missing = [t.figure for t in b.targets if t.figure not in r["figures"]]
        if missing:
            lines += ["", f"Targets without a figure in this run: {', '.join(f'`{k}`' for k in missing)}."]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
