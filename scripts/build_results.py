"""Build docs/results.md, README.md's results block and docs/benchmarks.md from the JSON files in docs/results/.

    python scripts/build_results.py --write   # rewrite the three
    python scripts/build_results.py --check   # exit 1 if any differs from what --write would write

docs/benchmarks.md comes from docs/results/bench/*.json (``infravla bench NAME --out FILE``); what it
shows is declared in scripts/benchmarks_page.py.

Every figure on the page is read from docs/results/*.json (each file is keyed by run name; a run is an
evaluation summary such as {"rollouts", "sr", "route_share", "clearance_m", "decision_share", ...}).
What goes where is the declarative list TABLES below: one Table per paper table, one Row per line, each
row naming its results file, its run key(s) (one per training seed; several keys give mean ± sample std
over the seeds, computed with scripts/seed_summary.py and rounded half up as it does), the paper's
figure as the paper prints it, the command that reproduces it and the notebook entry that tells its
story. README_ROWS picks the rows of the README's one table. To show a new results file, add Rows
(or a Table) naming it; a results file that no row names is simply not shown.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import benchmarks_page  # noqa: E402
from seed_summary import METRICS, fmt, summarize  # noqa: E402

RESULTS_DIR = ROOT / "docs" / "results"
PAGE = ROOT / "docs" / "results.md"
README = ROOT / "README.md"
BENCH_PAGE = ROOT / "docs" / "benchmarks.md"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"

# kind: (scale, decimal places, unit) as seed_summary prints them; "int" is printed as is
KINDS = {"pct": (100, 1, " %"), "m": (1, 2, " m"), "int": None}


@dataclass(frozen=True)
class Col:
    header: str
    metric: tuple[str, ...]  # path inside a run's dict, e.g. ("sr",) or ("seen", "sr")
    kind: str = "pct"
    optional: bool = False  # a run without this metric shows ``missing`` instead of stopping the build
    missing: str = "not run"  # "-" where the metric does not apply to the row (a spatial row's decision)


@dataclass(frozen=True)
class Row:
    id: str
    label: str
    file: str  # a file in docs/results/
    keys: tuple  # run keys, one per training seed; a key is a str or a tuple path into the file
    paper: str  # the paper's figure, as printed in the paper (or "-" where the paper has none)
    command: str | tuple[str, ...]  # what reproduces the row (training; the table says how it is evaluated)
    notebook: str  # the docs/notebook entry that tells the row's story


@dataclass(frozen=True)
class Table:
    id: str
    title: str
    about: str  # data, passes, seeds: one or two sentences
    evaluate: str  # the evaluation command
    paper_header: str
    cols: tuple[Col, ...]
    rows: tuple[Row, ...]


SR, DEC, CLR, ROUTE = (
    Col("SR", ("sr",)),
    Col("decision", ("decision_share",)),
    Col("clearance", ("clearance_m",), "m"),
    Col("route share", ("route_share",)),
)
PASSES = Col("passes", ("repeats",), "int")
SEM, SPA = "semantic_dart.json", "spatial_dart.json"
S3 = ("", "_seed1", "_seed2")  # the semantic/spatial files' key suffixes for training seeds 0, 1, 2
NB_SEM_DART = "2026-12-13-semantic-disturbed-data.md"
NB_SEM_SEEDS = "2026-12-14-semantic-three-seeds-disturbed.md"
NB_SPA_528 = "2026-12-18-spatial-shipped-recipe-528-scenes.md"
NB_SPA_264 = "2026-12-14-spatial-disturbed-data.md"
NB_SPA_NOUP = "2026-12-20-spatial-shortcut-example.md"
NB_PATCH = "2026-12-21-patch-stem-latency.md"
# (training seed, suffix of its recovery set) of the fast layout's stage-2 rows
FAST_SEEDS = ((0, ""), (1, "-seed1"), (2, "-seed2"))


def seeds(prefix: str) -> tuple[str, ...]:
    return tuple(prefix + s for s in S3)


TABLES: tuple[Table, ...] = (
    Table(
        "table-ii",
        "Table II: semantic task, closed loop",
        "Disturbed demonstrations with a moved start (`infravla datagen --task semantic --scenes 150 --seed 0 "
        "--workers 2 --out data/semantic-dart --start-jitter-m 0.3 --start-jitter-deg 20 --disturbance 0.5`), "
        "four evaluation passes of the 52 test scenarios per run; the last two rows are the paper's kind of data "
        "(no disturbance, fixed start, 1500 steps).",
        "infravla eval --checkpoint CKPT --split test --max-steps 150 --repeats 4 --out FILE",
        "paper SR / clearance",
        (SR, DEC, CLR),
        (
            Row(
                "baseline",
                "baseline, no CCTV (`semantic-baseline`)",
                SEM,
                seeds("baseline"),
                "34.0 % / 0.67 m",
                "infravla train --config semantic-baseline --out runs/semantic-baseline-seedS --seed S",
                NB_SEM_SEEDS,
            ),
            Row(
                "noup",
                "InfraVLA, no upsampling (`semantic-noup`)",
                SEM,
                ("noup",),
                "36.0 % / 0.62 m",
                "infravla train --config semantic-noup --out runs/semantic-noup",
                NB_SEM_DART,
            ),
            Row(
                "stage1",
                "InfraVLA stage 1, upsampling (`semantic-stage1`)",
                SEM,
                seeds("stage1"),
                "100.0 % / 0.71 m",
                "infravla train --config semantic-stage1 --out runs/semantic-stage1-seedS --seed S",
                NB_SEM_SEEDS,
            ),
            Row(
                "stage2",
                "+ recovery, stage 2 (`semantic-stage2`)",
                SEM,
                seeds("stage2"),
                "100.0 % / 1.27 m",
                (
                    "infravla mine-recovery --checkpoint runs/semantic-stage1-seedS/policy --data data/semantic-dart "
                    "--out data/semantic-dart-recovery-seedS --k 48 --seed S",
                    "infravla train --config semantic-stage2 --out runs/semantic-stage2-seedS --seed S "
                    "--init runs/semantic-stage1-seedS/policy --recovery data/semantic-dart-recovery-seedS",
                ),
                NB_SEM_SEEDS,
            ),
            Row(
                "stage1-paperdata",
                "stage 1, paper's kind of data",
                "semantic_eval_passes.json",
                ("s1-s0", "s1-s1", "s1-s2"),
                "100.0 % / 0.71 m",
                "infravla train --config semantic-stage1 --out runs/semantic-stage1-paperdata-seedS "
                "--data data/semantic --steps 1500 --seed S",
                "2026-12-13-evaluation-noise.md",
            ),
            Row(
                "stage2-paperdata",
                "stage 2, paper's kind of data",
                "semantic_eval_passes.json",
                ("s2-s0", "s2-s1", "s2-s2"),
                "100.0 % / 1.27 m",
                (
                    "infravla mine-recovery --checkpoint runs/semantic-stage1-paperdata-seedS/policy --data data/semantic "
                    "--out data/semantic-recovery-seedS --k 48 --seed S",
                    "infravla train --config semantic-stage2 --out runs/semantic-stage2-paperdata-seedS --seed S "
                    "--data data/semantic --init runs/semantic-stage1-paperdata-seedS/policy "
                    "--recovery data/semantic-recovery-seedS",
                ),
                "2026-12-13-evaluation-noise.md",
            ),
        ),
    ),
    Table(
        "table-iii",
        "Table III: unseen instruction words (synonyms)",
        "The 96 rollouts of the synonym split (two unseen words per object, 12 rollouts each), one pass; "
        "the paper gives SR per word (seven of its eight synonyms at 66.7 % or more).",
        "infravla eval --checkpoint CKPT --split synonyms --max-steps 150 --out FILE",
        "paper SR",
        (SR, DEC),
        (
            Row(
                "stage1",
                "InfraVLA stage 1 (`semantic-stage1`)",
                SEM,
                ("stage1_synonyms",),
                "25.0-100.0 % per word",
                "infravla train --config semantic-stage1 --out runs/semantic-stage1",
                "2026-12-13-synonyms.md",
            ),
            Row(
                "aliases",
                "stage 1 with training aliases (not the paper's recipe)",
                SEM,
                ("stage1_aliases05_synonyms",),
                "-",
                "infravla train --config semantic-stage1 --out runs/semantic-stage1-aliases --instruction-aliases 0.5",
                "2026-12-13-synonyms.md",
            ),
            Row(
                "relevance1",
                "relevance channel, stage 1 (`semantic-stage1-relevance`, not the paper's recipe)",
                SEM,
                tuple(f"stage1_relevance_noinstr_aliases05_7500{s}_synonyms" for s in S3),
                "-",
                "infravla train --config semantic-stage1-relevance --out runs/semantic-stage1-relevance-seedS --seed S",
                "2026-12-13-synonyms.md",
            ),
            Row(
                "relevance2",
                "relevance channel, stage 2 (`semantic-stage2-relevance`)",
                SEM,
                ("stage2_relevance_noinstr_aliases05_synonyms",),
                "25.0-100.0 % per word",
                "infravla train --config semantic-stage2-relevance --out runs/semantic-stage2-relevance "
                "--init semantic-stage1-relevance",
                "2026-12-13-synonyms.md",
            ),
        ),
    ),
    Table(
        "table-iv",
        "Table IV: semantic task, out of distribution",
        "Disturbed data with every scene that puts the forklift in the north-west aisle held out "
        "(`infravla datagen ... --holdout-ood --out data/semantic-dart-holdout`), one training seed, one pass.",
        "infravla eval --checkpoint CKPT --split ood --max-steps 150 --out FILE (and --split test)",
        "paper SR (stage 2)",
        (Col("rollouts", ("rollouts",), "int"), SR, DEC),
        (
            Row(
                "s1-test",
                "stage 1, in distribution (test split)",
                "semantic_ood.json",
                ("dart_stage1_test",),
                "-",
                "infravla train --config semantic-ood-stage1 --out runs/semantic-ood-stage1",
                "2026-12-13-semantic-ood.md",
            ),
            Row(
                "s1-other",
                "stage 1, held-out scene, other target",
                "semantic_ood.json",
                (("dart_stage1_ood", "other_targets"),),
                "-",
                "infravla train --config semantic-ood-stage1 --out runs/semantic-ood-stage1",
                "2026-12-13-semantic-ood.md",
            ),
            Row(
                "s1-forklift",
                "stage 1, held-out scene, forklift",
                "semantic_ood.json",
                (("dart_stage1_ood", "forklift"),),
                "-",
                "infravla train --config semantic-ood-stage1 --out runs/semantic-ood-stage1",
                "2026-12-13-semantic-ood.md",
            ),
            Row(
                "s2-test",
                "stage 2, in distribution (test split)",
                "semantic_ood.json",
                ("dart_stage2_test",),
                "100.0 %",
                "infravla train --config semantic-ood-stage2 --out runs/semantic-ood-stage2",
                "2026-12-13-semantic-ood.md",
            ),
            Row(
                "s2-other",
                "stage 2, held-out scene, other target",
                "semantic_ood.json",
                (("dart_stage2_ood", "other_targets"),),
                "99.0 %",
                "infravla train --config semantic-ood-stage2 --out runs/semantic-ood-stage2",
                "2026-12-13-semantic-ood.md",
            ),
            Row(
                "s2-forklift",
                "stage 2, held-out scene, forklift",
                "semantic_ood.json",
                (("dart_stage2_ood", "forklift"),),
                "88.2 %",
                "infravla train --config semantic-ood-stage2 --out runs/semantic-ood-stage2",
                "2026-12-13-semantic-ood.md",
            ),
        ),
    ),
    Table(
        "table-v",
        "Table V: spatial task, closed loop",
        "The 72 systematic test scenarios. The shipped recipe: disturbed data of 528 scenes (`infravla datagen "
        "--task spatial --scenes 528 --seed 0 --workers 2 --out data/spatial-dart-528 --start-jitter-m 0.3 "
        "--start-jitter-deg 20 --disturbance 0.5`), stage 1 and the baseline trained 10000 steps (the configs' "
        "defaults); the last three rows are the paper-size set (264 scenes, 5000 steps), shipped until 2026-12-18.",
        "infravla eval --checkpoint CKPT --split test --max-steps 300 --repeats 4 --out FILE",
        "paper SR / route share",
        (SR, ROUTE, CLR, PASSES),
        (
            Row(
                "baseline",
                "baseline, no CCTV (`spatial-baseline`)",
                SPA,
                tuple(f"scenes528_10k_baseline_seed{s}" for s in range(3)),
                "73.6 % / 55.6 %",
                "infravla train --config spatial-baseline --out runs/spatial-baseline-seedS --seed S",
                NB_SPA_528,
            ),
            Row(
                "stage1",
                "InfraVLA stage 1 (`spatial-stage1`)",
                SPA,
                tuple(f"scenes528_10k_stage1_seed{s}" for s in range(3)),
                "77.8 % / 44.4 %",
                "infravla train --config spatial-stage1 --out runs/spatial-stage1-seedS --seed S",
                NB_SPA_528,
            ),
            Row(
                "stage2",
                "+ recovery, stage 2, K = 24 (`spatial-stage2`)",
                SPA,
                tuple(f"scenes528_10k_stage2_seed{s}" for s in range(3)),
                "100.0 % / 95.8 %",
                (
                    "infravla mine-recovery --checkpoint runs/spatial-stage1-seedS/policy --data data/spatial-dart-528 "
                    "--out data/spatial-dart-528-recovery-seedS --k 24 --seed S",
                    "infravla train --config spatial-stage2 --out runs/spatial-stage2-seedS --seed S "
                    "--init runs/spatial-stage1-seedS/policy --recovery data/spatial-dart-528-recovery-seedS",
                ),
                NB_SPA_528,
            ),
            Row(
                "noup",
                "stage 1 without upsampling, 132 scenes, 2500 steps (`spatial-noup`, the shortcut example; not a paper row)",
                SPA,
                ("noup_132_2500_seed0",),
                "-",
                (
                    "infravla datagen --task spatial --scenes 132 --seed 0 --workers 2 --out data/spatial-dart-132 "
                    "--start-jitter-m 0.3 --start-jitter-deg 20 --disturbance 0.5",
                    "infravla train --config spatial-noup --out runs/spatial-noup",
                ),
                NB_SPA_NOUP,
            ),
            Row(
                "baseline-264",
                "baseline, 264 scenes, 5000 steps",
                SPA,
                seeds("baseline"),
                "73.6 % / 55.6 %",
                "infravla train --config spatial-baseline --out runs/spatial-baseline-264-seedS "
                "--data data/spatial-dart --steps 5000 --seed S",
                NB_SPA_264,
            ),
            Row(
                "stage1-264",
                "stage 1, 264 scenes, 5000 steps",
                SPA,
                seeds("stage1"),
                "77.8 % / 44.4 %",
                "infravla train --config spatial-stage1 --out runs/spatial-stage1-264-seedS "
                "--data data/spatial-dart --steps 5000 --seed S",
                NB_SPA_264,
            ),
            Row(
                "stage2-264",
                "stage 2, 264 scenes",
                SPA,
                seeds("stage2"),
                "100.0 % / 95.8 %",
                (
                    "infravla mine-recovery --checkpoint runs/spatial-stage1-264-seedS/policy --data data/spatial-dart "
                    "--out data/spatial-dart-recovery-seedS --k 24 --seed S",
                    "infravla train --config spatial-stage2 --out runs/spatial-stage2-264-seedS --seed S "
                    "--data data/spatial-dart --init runs/spatial-stage1-264-seedS/policy "
                    "--recovery data/spatial-dart-recovery-seedS",
                ),
                NB_SPA_264,
            ),
        ),
    ),
    Table(
        "table-vi",
        "Table VI: architecture ablations",
        "Semantic stage 1 on the disturbed data with one switch flipped, training seed 0, four passes of the 52 "
        "test scenarios. The causal rows use the paper's causal mask (`policy.causal`); the read-only rows are "
        "ours (`policy.cctv_read_only`, the latency target), not in the paper.",
        "infravla eval --checkpoint CKPT --split test --max-steps 150 --repeats 4 --out FILE",
        "paper SR / clearance",
        (SR, DEC, CLR),
        (
            Row(
                "stage1",
                "InfraVLA stage 1 (`semantic-stage1`)",
                SEM,
                ("stage1",),
                "100.0 % / 0.71 m",
                "infravla train --config semantic-stage1 --out runs/semantic-stage1",
                "2026-12-14-table-vi-ablations.md",
            ),
            *(
                Row(
                    name,
                    label,
                    SEM,
                    (f"ablation_{key}",),
                    paper,
                    f"infravla train --config semantic-ablation-{name} --out runs/semantic-ablation-{name}",
                    "2026-12-14-table-vi-ablations.md",
                )
                for name, key, label, paper in (
                    ("16tokens", "16tokens", "16 CCTV tokens per view", "28.0 % / 0.77 m"),
                    ("shared-encoder", "shared_encoder", "shared CCTV encoder", "96.0 % / 0.61 m"),
                    ("cctv-first", "cctv_first", "CCTV tokens first", "94.0 % / 0.65 m"),
                    ("frozen-onboard", "frozen_onboard", "frozen on-board encoder", "90.0 % / 0.59 m"),
                    ("frozen-backbone", "frozen_backbone", "frozen on-board encoder and backbone", "26.0 % / 0.61 m"),
                    ("causal", "causal", "causal mask, CCTV tokens after the instruction", "100.0 % / 0.71 m"),
                    ("causal-cctv-first", "causal_cctv_first", "causal mask, CCTV tokens first", "94.0 % / 0.65 m"),
                )
            ),
            Row(
                "readonly1",
                "read-only CCTV tokens, stage 1 (`semantic-stage1-readonly`)",
                SEM,
                ("stage1_readonly",),
                "-",
                "infravla train --config semantic-stage1-readonly --out runs/semantic-stage1-readonly",
                "2026-12-15-read-only-cctv-latency.md",
            ),
            Row(
                "readonly2",
                "read-only CCTV tokens, stage 2 (`semantic-stage2-readonly`)",
                SEM,
                ("stage2_readonly",),
                "-",
                "infravla train --config semantic-stage2-readonly --out runs/semantic-stage2-readonly "
                "--init semantic-stage1-readonly",
                "2026-12-15-read-only-cctv-latency.md",
            ),
            Row(
                "fast1",
                "read-only, instruction readers, the CCTV branch's own patch stem, stage 1 (`semantic-stage1-fast`; "
                "four views at 1.3x the no-CCTV step)",
                SEM,
                ("stage1_fast",),
                "-",
                "infravla train --config semantic-stage1-fast --out runs/semantic-stage1-fast",
                NB_PATCH,
            ),
            *(
                Row(
                    f"fast2s{seed}",
                    f"the same, stage 2, seed {seed} (not shipped)",
                    SEM,
                    (f"stage2_fast_seed{seed}",),
                    "-",
                    "infravla mine-recovery --checkpoint semantic-stage1-fast --data data/semantic-dart --out "
                    f"data/semantic-dart-recovery-fast{suffix} --k 48 --seed {seed}, then infravla train --config "
                    f"semantic-stage2-fast --init semantic-stage1-fast --recovery data/semantic-dart-recovery-fast{suffix} "
                    f"--seed {seed} --out runs/semantic-stage2-fast{suffix}",
                    NB_PATCH,
                )
                for seed, suffix in FAST_SEEDS
            ),
            *(
                Row(
                    f"fast2half{seed}",
                    f"the same, stage 2 at half the learning rate, seed {seed} (not shipped)",
                    SEM,
                    (f"stage2_fast_lr_half_seed{seed}",),
                    "-",
                    f"infravla train --config semantic-stage2-fast --lr 0.00025 --seed {seed} --recovery "
                    f"data/semantic-dart-recovery-fast{suffix} --out runs/semantic-stage2-fast-lr-half-seed{seed} "
                    "(the recovery sets of the rows above)",
                    NB_PATCH,
                )
                for seed, suffix in FAST_SEEDS
            ),
        ),
    ),
    Table(
        "table-vii",
        "Table VII: spatial task, out of distribution",
        "Disturbed data with the patterns EN and WS+ES held out (`infravla datagen ... --holdout-ood --out "
        "data/spatial-dart-holdout`), recovery data (K = 30) mined from the seen patterns only; training seed 0, "
        "two passes of the 54 seen and 18 held-out scenarios.",
        "infravla eval --checkpoint CKPT --split test --max-steps 300 --repeats 2 --out FILE",
        "paper seen / held-out",
        (
            Col("seen SR", ("seen", "sr")),
            Col("held-out SR", ("held_out", "sr")),
            Col("held-out route share", ("held_out", "route_share")),
        ),
        (
            Row(
                "stage1",
                "stage 1",
                "spatial_ood.json",
                ("stage1",),
                "75.9 % / 33.3 %",
                "infravla train --config spatial-ood-stage1 --out runs/spatial-ood-stage1",
                "2026-12-14-spatial-ood.md",
            ),
            Row(
                "stage2",
                "+ recovery, stage 2, K = 30",
                "spatial_ood.json",
                ("stage2_k30",),
                "100.0 % / 88.9 %",
                "infravla train --config spatial-ood-stage2 --out runs/spatial-ood-stage2",
                "2026-12-14-spatial-ood.md",
            ),
        ),
    ),
    Table(
        "stage-0",
        "Stage 0: the language-aligned vision encoder (miniature SigLIP)",
        'Naming accuracy on 60 held-out scenes by cosine to the MiniLM embedding of "a {name}" among the four '
        "objects (chance 25 %); the paper uses a pretrained SigLIP and reports no such figure.",
        "infravla pretrain vision --out infravla/checkpoints/vision",
        "paper",
        (
            Col("per cell", ("cells", "accuracy")),
            Col("per object", ("objects", "accuracy")),
            Col("per pooled CCTV token", ("pooled_cctv_tokens", "accuracy")),
        ),
        tuple(
            Row(
                key,
                label,
                "vision_probe.json",
                ((probe, key),),
                "-",
                "infravla pretrain vision --out DIR",
                "2026-12-13-stage0-vision-encoder.md",
            )
            for probe, key, label in (
                ("probe", "canonical", "training names"),
                ("probe", "synonym1", "unseen: lift truck, canister, package, safety cone"),
                ("probe", "synonym2", "unseen: vehicle, oil drum, crate, witch's hat"),
                ("probe_untrained", "canonical", "training names, untrained encoder"),
            )
        ),
    ),
    Table(
        "binding-probe",
        "The binding probe: which ceiling view shows the named object?",
        "The policy's token machinery reads the four ceiling views at the start pose and names the target's "
        "aisle; 100 held-out scenes x 4 instructions (chance 25 %). Not in the paper.",
        "infravla pretrain binding-probe --out DIR",
        "paper",
        (
            Col("held-out accuracy", ("test_accuracy",)),
            Col("first step >= 90 %", ("first_step_above_90pct",), "int"),
            Col("synonyms 1", ("synonym1_accuracy",)),
            Col("synonyms 2", ("synonym2_accuracy",)),
        ),
        tuple(
            Row(
                key,
                label,
                "binding_probe.json",
                (key,),
                "-",
                "infravla pretrain binding-probe --out DIR",
                "2026-12-13-binding-probe.md",
            )
            for key, label in (
                ("aligned_encoder", "aligned encoder, similarity init, read at the instruction token"),
                ("aligned_encoder_instructed_query_token", "the same, read at a query token carrying the instruction"),
                ("aligned_encoder_query_token", "the same, read at a query token of learned content"),
                ("aligned_encoder_no_similarity_init", "aligned encoder, default attention init"),
                ("untrained_encoder", "untrained encoder, similarity init"),
            )
        ),
    ),
)

GEN = "semantic_general.json"
NB_GEN = "2026-12-18-generalisation.md"
NB_POSE = "2026-12-21-anystart-robot-pose.md"
TABLES = TABLES + (
    Table(
        "generalisation",
        "Generalisation: instructions as people type them, any start pose (not in the paper)",
        "The held-out splits of issue 36, one pass each: `phrasing` (16 phrasings of ours x 12 rollouts), "
        "`phrasing-blind` (24 phrasings written by someone who saw neither the code nor the training phrasings), "
        "`anystart` (48 starts beside shelf ends, beside walls and anywhere, half facing away from the goal), "
        "`synonyms` (Table III's words); `test` as in Table II. The paper names fixed start poses as a limitation. "
        "Semantic rows unless the row says spatial (its `anystart` split: 48 starts the same way, the test "
        "set's blocking patterns).",
        "infravla eval --checkpoint CKPT --split SPLIT [--max-steps 150] --out FILE, then "
        "python scripts/add_result.py docs/results/semantic_general.json RUN.SPLIT FILE",
        "paper",
        tuple(
            Col(header, (split, "sr"), optional=True)
            for header, split in (
                ("phrasing", "phrasing"),
                ("phrasing-blind", "phrasing-blind"),
                ("anystart", "anystart"),
                ("synonyms", "synonyms"),
                ("synonyms-blind", "synonyms-blind"),
                ("test", "test"),
            )
        ),
        (
            Row(
                "shipped-stage2",
                "the paper's recipe, stage 2 (`semantic-stage2`); a typed instruction is grounded to the nearest "
                "of the four it was trained on (`instruction_vocabulary`)",
                GEN,
                ("shipped_stage2",),
                "-",
                "infravla train --config semantic-stage2 --out runs/semantic-stage2",
                NB_GEN,
            ),
            Row(
                "shipped-stage1",
                "the paper's recipe, stage 1 (`semantic-stage1`), grounded the same way",
                GEN,
                ("shipped_stage1",),
                "-",
                "infravla train --config semantic-stage1 --out runs/semantic-stage1",
                NB_GEN,
            ),
            Row(
                "ungrounded-stage2",
                "the same `semantic-stage2` weights with `instruction_vocabulary: []` (the embedding as it is, "
                "the paper's layout before grounding)",
                GEN,
                ("ungrounded_stage2",),
                "-",
                "a copy of the checkpoint folder with policy.instruction_vocabulary set to []",
                NB_GEN,
            ),
            Row(
                "frombase-stage1",
                "mixed starts + training phrasings, stage 1 from the base, 3000 steps (a failed try)",
                GEN,
                ("frombase_stage1_s0",),
                "-",
                "infravla train --config semantic-stage1-general --out runs/semantic-stage1-general-frombase "
                "--init base --steps 3000",
                NB_GEN,
            ),
            Row(
                "spatial-stage2",
                "spatial task: the paper's recipe, stage 2 (`spatial-stage2`; its anystart route share 50 %)",
                GEN,
                ("spatial_stage2",),
                "-",
                "infravla train --config spatial-stage2 --out runs/spatial-stage2",
                NB_GEN,
            ),
            Row(
                "anystart-continued",
                "mixed starts, canonical instructions: `semantic-stage2` continued 2500 steps, snippets at a quarter "
                "(`semantic-anystart`, not shipped)",
                GEN,
                ("anystart_stage1_s0",),
                "-",
                "infravla train --config semantic-anystart --out runs/semantic-anystart",
                NB_GEN,
            ),
            Row(
                "anystart-stage2",
                "the same, then the paper's stage 2 on it (recovery mined on the mixed starts, K = 48, 500 steps; "
                "`semantic-stage2-anystart`, not shipped)",
                GEN,
                ("anystart_stage2_s0",),
                "-",
                "infravla train --config semantic-stage2-anystart --out runs/semantic-stage2-anystart",
                NB_GEN,
            ),
            Row(
                "anystart-pose-continued",
                "mixed starts as in `semantic-anystart`, with the robot's own pose in the goal token (`policy.robot_pose`, added at zero to "
                "`semantic-stage2`), 2500 steps (`semantic-anystart-pose`, not shipped)",
                GEN,
                ("anystart_pose_stage1_s0",),
                "-",
                "STEPS=2500 CONFIG=semantic-anystart-pose bash scripts/semantic_anystart.sh",
                NB_POSE,
            ),
            Row(
                "anystart-pose-stage2",
                "the same, then the paper's stage 2 on it (recovery mined on the mixed starts, K = 48, 500 steps; "
                "not shipped)",
                GEN,
                ("anystart_pose_stage2_s0",),
                "-",
                "STEPS=2500 CONFIG=semantic-anystart-pose bash scripts/semantic_anystart.sh",
                NB_POSE,
            ),
            Row(
                "anystart-pose6000-continued",
                "mixed starts with the robot's pose as above, 6000 steps instead of 2500 (not shipped)",
                GEN,
                ("anystart_pose6000_stage1_s0",),
                "-",
                "STEPS=6000 CONFIG=semantic-anystart-pose bash scripts/semantic_anystart.sh",
                NB_POSE,
            ),
            Row(
                "anystart-pose6000-stage2",
                "the same 6000-step run, then the paper's stage 2 on it (K = 48, 500 steps; not shipped)",
                GEN,
                ("anystart_pose6000_stage2_s0",),
                "-",
                "STEPS=6000 CONFIG=semantic-anystart-pose bash scripts/semantic_anystart.sh",
                NB_POSE,
            ),
            Row(
                "anystart-pose10000-continued",
                "mixed starts with the robot's pose as above, 10,000 steps (not shipped)",
                GEN,
                ("anystart_pose10000_stage1_s0",),
                "-",
                "STEPS=10000 CONFIG=semantic-anystart-pose bash scripts/semantic_anystart.sh",
                NB_POSE,
            ),
            Row(
                "anystart-pose6000-stage2-any-start",
                "the same 6000-step run, then stage 2 on recovery mined from its any-start scenes only, each rolled "
                "out from its own start (`mine-recovery --around any-start`, K = 48, 500 steps; not shipped)",
                GEN,
                ("anystart_pose6000_stage2_anystart_s0",),
                "-",
                "STEPS=6000 CONFIG=semantic-anystart-pose AROUND=any-start bash scripts/semantic_anystart.sh",
                NB_POSE,
            ),
            Row(
                "continued-stage1",
                "the same data, the shipped stage 1 continued 2000 steps (`semantic-stage1-general`, not shipped)",
                GEN,
                ("continued_stage1_s0",),
                "-",
                "infravla train --config semantic-stage1-general --out runs/semantic-stage1-general-s0",
                NB_GEN,
            ),
        ),
    ),
)

# The README's one table: (table id, row id, the columns shown beside the paper's figure)
NB_ONNX = "2026-12-20-onnx-parity-and-ray.md"
TABLES = TABLES + (
    Table(
        "onnx",
        "The exported ONNX file against its torch checkpoint (not in the paper)",
        "`infravla export` writes the merged policy; onnxruntime runs its whole forward pass each step, while "
        "torch updates the ceiling tokens incrementally, so the two agree to float rounding (waypoints within "
        "1e-4). One pass over the test split and `infravla probe` on each path.",
        "python scripts/onnx_parity.py semantic-stage2 spatial-stage2 semantic-stage1-fast --out docs/results/onnx_parity.json "
        "(infravla eval --split test, one pass, and infravla probe, on the checkpoint and on its export)",
        "paper",
        (
            SR,
            Col("probe verdict", ("verdict",), "int"),
            Col("swap score", ("swap_score",)),
            Col("closed-loop swap", ("closed_loop_swap_score",)),
            Col("outcomes as torch's", ("same_outcome_share",)),
        ),
        tuple(
            Row(
                f"{ckpt}-{path}",
                f"`{ckpt}`" + (", torch" if path == "torch" else ", exported, onnxruntime"),
                "onnx_parity.json",
                (f"{ckpt}/{path}",),
                "-",
                "infravla export --checkpoint CKPT --onnx CKPT.onnx" if path == "onnx" else "shipped",
                NB_PATCH if ckpt.endswith("-fast") else NB_ONNX,
            )
            for ckpt in ("semantic-stage2", "spatial-stage2", "semantic-stage1-fast")
            for path in ("torch", "onnx")
        ),
    ),
)

NB_FAC = "2026-12-20-facility-as-data.md"
NB_LARGE = "2026-12-21-large-hall-policies.md"
# The tasks with policies trained in large, each with its command. Spatial is the paper-size set: the 528-scene
# recipe's stem features do not fit a 24 GB machine (NB_LARGE).
LARGE_RECIPES = {
    "semantic": "TASK=semantic bash scripts/large_facility.sh",
    "spatial": "TASK=spatial SCENES=264 STEPS=5000 REPEATS=2 bash scripts/large_facility.sh",
}
TABLES = TABLES + (
    Table(
        "facilities",
        "Facilities: the shipped policies in the larger hall (not in the paper)",
        "The shipped stage-2 checkpoints on their test split in the paper's hall (the torch rows of the ONNX "
        "table) and in `large` (three rows of shelves, six aisles, eight ceiling cameras; docs/facility.md), "
        "shown only the four corner cameras they were trained with, one pass; then the policies trained in "
        "`large` by the same recipe on its own data, all eight cameras, read-only CCTV tokens "
        "(`scripts/large_facility.sh`; spatial on the paper-size set, 264 scenes and 5000 stage-1 steps), "
        "four passes (spatial: two). One seed.",
        "infravla eval --checkpoint CKPT --facility large [--cameras NW NE SW SE] --split test --out FILE "
        "(--max-steps 150 semantic, 300 spatial; for the policies trained in large --repeats 4 semantic, "
        "2 spatial); "
        "docs/results/facilities.json holds the metrics",
        "paper",
        (
            SR,
            Col("decision", ("decision_share",), optional=True, missing="-"),
            Col("route share", ("route_share",), optional=True, missing="-"),
            Col("collisions", ("collisions",), "int"),
            Col("rollouts", ("rollouts",), "int"),
        ),
        tuple(
            Row(
                f"{ckpt}-{hall}",
                f"`{ckpt}`, " + ("the paper's hall" if hall == "paper" else "`large`, corner cameras"),
                "onnx_parity.json" if hall == "paper" else "facilities.json",
                (f"{ckpt}/torch",) if hall == "paper" else (f"{ckpt}/large-corners",),
                "-",
                "shipped",
                NB_FAC,
            )
            for ckpt in ("semantic-stage2", "spatial-stage2")
            for hall in ("paper", "large")
        )
        + tuple(
            Row(
                f"large-{task}-{stage}",
                f"`large-{task}-{stage}`, `large`, eight cameras",
                "facilities.json",
                (f"large-{task}-{stage}/large",),
                "-",
                command,
                NB_LARGE,
            )
            for task, command in LARGE_RECIPES.items()
            for stage in ("stage1", "stage2")
        )
        + tuple(
            Row(
                f"large-{task}-stage2-paper",
                f"`large-{task}-stage2`, the paper's hall (one pass)",
                "facilities.json",
                (f"large-{task}-stage2/paper",),
                "-",
                command,
                NB_LARGE,
            )
            for task, command in LARGE_RECIPES.items()
        ),
    ),
)

README_ROWS = (
    ("table-ii", "baseline", ("SR", "clearance")),
    ("table-ii", "stage1", ("SR", "clearance")),
    ("table-ii", "stage2", ("SR", "clearance")),
    ("table-iii", "relevance2", ("SR",)),
    ("generalisation", "shipped-stage2", ("phrasing", "phrasing-blind", "synonyms", "anystart")),
    ("table-iv", "s2-forklift", ("SR",)),
    ("table-v", "baseline", ("SR", "route share")),
    ("table-v", "stage1", ("SR", "route share")),
    ("table-v", "stage2", ("SR", "route share")),
    ("table-vii", "stage2", ("seen SR", "held-out SR")),
)


def load(name: str, cache: dict) -> dict:
    if name not in cache:
        with open(RESULTS_DIR / name) as f:
            cache[name] = json.load(f)
    return cache[name]


def lookup(data: dict, path, where: str):
    node = data
    for part in (path,) if isinstance(path, str) else path:
        if not isinstance(node, dict) or part not in node:
            raise SystemExit(f"build_results: {where}: no {part!r} (path {path!r})")
        node = node[part]
    return node


def has(data: dict, path) -> bool:
    for part in path:
        if not isinstance(data, dict) or part not in data:
            return False
        data = data[part]
    return True


def cell(row: Row, col: Col, cache: dict) -> str:
    data = load(row.file, cache)
    runs = [lookup(data, k, f"{row.file}") for k in row.keys]
    if col.optional and any(not has(run, col.metric) for run in runs):
        return col.missing
    values = [lookup(run, col.metric, f"{row.file} {k}") for run, k in zip(runs, row.keys)]
    if col.kind == "int":
        shown = []
        for v in values:
            s = "never" if v is None else str(v)
            if s not in shown:
                shown.append(s)
        return " / ".join(shown)
    scale, places, unit = KINDS[col.kind]
    if len(values) == 1:
        return fmt(values[0], scale, places) + unit
    if len(col.metric) == 1 and col.metric[0] in METRICS:
        s = summarize(dict(zip(map(str, range(len(runs))), runs)), [str(i) for i in range(len(runs))])[col.metric[0]]
        mean, std = s["mean"], s["std"]
    else:  # the same statistics as seed_summary.summarize, for the metrics it does not print
        mean, std = statistics.mean(values), statistics.stdev(values)
    return f"{fmt(mean, scale, places)} ± {fmt(std, scale, places)}{unit}"


def command_md(command) -> str:
    return ", then ".join(f"`{c}`" for c in ((command,) if isinstance(command, str) else command))


def seeds_cell(row: Row) -> str:
    return "1" if len(row.keys) == 1 else f"{len(row.keys)} (mean ± std)"


def table_md(t: Table, cache: dict) -> list[str]:
    head = ["row", *(c.header for c in t.cols), t.paper_header, "seeds", "reproduce", "story"]
    out = [
        f"## {t.title}",
        "",
        t.about,
        f"Evaluation: `{t.evaluate}`.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in t.rows:
        cells = [
            r.label,
            *(cell(r, c, cache) for c in t.cols),
            r.paper,
            seeds_cell(r),
            command_md(r.command),
            f"[entry](notebook/{r.notebook})",
        ]
        out.append("| " + " | ".join(cells) + " |")
    return out + [""]


def build_page(cache: dict) -> str:
    out = [
        "# Results",
        "",
        "<!-- Generated by `python scripts/build_results.py --write` from docs/results/*.json: edit the rows there,"
        " not this page (tests/test_docs.py fails when it is stale). -->",
        "",
        "Our figures beside the paper's, one table per paper table, every figure read from the JSON files in",
        "[results/](results/) (one key per run, the full per-pass reports). Rows with three training seeds show",
        "the mean ± sample standard deviation over the seeds of each seed's figure (`python scripts/seed_summary.py",
        "FILE KEY_SEED0 KEY_SEED1 KEY_SEED2`, rounded half up). SR: success rate; decision (semantic): share of",
        "rollouts that end on the named object's side of the hall (chance 25 %); route share (spatial): share",
        "through the same aisles as A*; clearance: mean closest distance to a shelf. Each table names its",
        "evaluation command, each row its training command (`--seed S` for the other seeds; stage 2 after",
        "`infravla mine-recovery` on that seed's stage 1) and the [notebook](notebook/README.md) entry with the",
        "full story: data generation, wall times, failures, and what was tried and did not work.",
        "",
        "Tables: " + ", ".join(f"[{t.title.split(':')[0]}](#{slug(t.title)})" for t in TABLES) + ".",
        "",
    ]
    for t in TABLES:
        out += table_md(t, cache)
    return "\n".join(out).rstrip("\n") + "\n"


def build_readme_block(cache: dict) -> str:
    by_id = {(t.id, r.id): (t, r) for t in TABLES for r in t.rows}
    out = [
        BEGIN,
        "<!-- generated by `python scripts/build_results.py --write` from docs/results/*.json -->",
        "",
        "| paper table | policy | ours | paper |",
        "|---|---|---|---|",
    ]
    for tid, rid, headers in README_ROWS:
        t, r = by_id[(tid, rid)]
        cols = {c.header: c for c in t.cols}
        ours = " / ".join(cell(r, cols[h], cache) for h in headers)
        n = "" if len(r.keys) == 1 else f" ({len(r.keys)} seeds)"
        out.append(
            f"| [{t.title.split(':')[0]}](docs/results.md#{slug(t.title)}) | {r.label} | {ours}{n} | {r.paper} |"
        )
    return "\n".join(out + ["", END])


def slug(title: str) -> str:
    """GitHub's heading anchor."""
    keep = "".join(ch for ch in title.lower() if ch.isalnum() or ch in " -_")
    return keep.replace(" ", "-")


def readme_with_block(text: str, block: str) -> str:
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < i:
        raise SystemExit(f"build_results: README.md lacks the {BEGIN} ... {END} markers")
    return text[:i] + block + text[j + len(END) :]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", action="store_true", help="write the results pages and README.md's results block")
    g.add_argument("--check", action="store_true", help="exit 1 if any differs from what --write would write")
    a = ap.parse_args(argv)
    cache: dict = {}
    readme_old = README.read_text()
    pages = [
        (PAGE, build_page(cache)),
        (README, readme_with_block(readme_old, build_readme_block(cache))),
        (BENCH_PAGE, benchmarks_page.build(RESULTS_DIR)),
    ]
    changed = [(p, new) for p, new in pages if new != (p.read_text() if p.exists() else "")]
    if a.write:
        for p, new in changed:
            p.write_text(new)
        return 0
    if changed:
        stale = ", ".join(str(p.relative_to(ROOT)) for p, _ in changed)
        print(f"build_results: {stale} out of date; run python scripts/build_results.py --write", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
