#!/usr/bin/env bash
# Policies for the larger bundled hall `large` (issue 41): the shipped recipe of TASK (semantic or
# spatial) in that hall, on its own data and all eight ceiling views (read-only CCTV tokens that carry
# their camera's pose): data, stage 1, recovery mined from stage 1 in the same hall, stage 2, REPEATS evaluation passes
# of the hall's test split for both stages, and the shortcut probe. Every step is skipped when its
# output exists and training resumes, so a killed run, rerun with the same command, picks up where it
# stopped.
#
#     TASK=semantic bash scripts/large_facility.sh   # from the repository root; about 2 h on 2 cores
#     TASK=spatial bash scripts/large_facility.sh    # the 528-scene, 10000-step recipe; see below
#     TASK=spatial SCENES=264 STEPS=5000 REPEATS=2 bash scripts/large_facility.sh   # the paper-size set
#
# The spatial recipe in `large` does not fit a 2-core, 24 GB machine: 528 scenes are about 234,000
# frames, whose frozen stem features (eight ceiling views) take about 26 GB, and data, stem encoding
# and 10000 steps take about 5 h (docs/notebook/2026-12-21-large-hall-policies.md). SCENES and STEPS
# set the paper-size set instead (264 scenes, 5000 steps; Table V's last rows in the paper's hall).
#
# Outputs: data/large-TASK-dart[-SCENES], runs/large-TASK-stage{1,2}, evals/large-TASK-stage{1,2}-test.json
# and evals/large-TASK-stage2-probe.json. `infravla checkpoints` lists them once copied to
# infravla/checkpoints/large-TASK-stage{1,2}.
set -euo pipefail
TASK=${TASK:-semantic}
REPEATS=${REPEATS:-4}
case "$TASK" in
    semantic) SCENES=${SCENES:-150}; D=data/large-semantic-dart; K=48; MAXSTEPS=150 ;;
    spatial) SCENES=${SCENES:-528}; D=data/large-spatial-dart-$SCENES; K=24; MAXSTEPS=300 ;;
    *) echo "TASK must be semantic or spatial, got '$TASK'" >&2; exit 2 ;;
esac
if [ "$TASK" = semantic ] && [ "$SCENES" != 150 ]; then D=data/large-semantic-dart-$SCENES; fi
STEPS_ARG=()
if [ -n "${STEPS:-}" ]; then STEPS_ARG=(--steps "$STEPS"); fi
R=runs/large-$TASK
mkdir -p evals
# `if` rather than `[ -f ] || cmd`: set -e does not stop at a failure on the left of || or &&.
if [ ! -f "$D/.complete" ]; then
    echo "== data ($(date))"
    infravla datagen --facility large --task "$TASK" --scenes "$SCENES" --seed 0 --workers 2 --out "$D" \
        --start-jitter-m 0.3 --start-jitter-deg 20 --disturbance 0.5
    touch "$D/.complete"
fi
if [ ! -f "$R-stage1/done" ]; then
    echo "== stage 1 ($(date))"
    infravla train --config "large-$TASK-stage1" --out "$R-stage1" --data "$D" "${STEPS_ARG[@]}"
    touch "$R-stage1/done"
fi
if [ ! -f "$D-recovery/.complete" ]; then
    echo "== recovery ($(date))"
    infravla mine-recovery --checkpoint "$R-stage1/policy" --data "$D" --out "$D-recovery" --k "$K" --seed 0
    touch "$D-recovery/.complete"
fi
if [ ! -f "$R-stage2/done" ]; then
    echo "== stage 2 ($(date))"
    infravla train --config "large-$TASK-stage2" --out "$R-stage2" --data "$D" \
        --init "$R-stage1/policy" --recovery "$D-recovery"
    touch "$R-stage2/done"
fi
for stage in stage2 stage1; do
    out=evals/large-$TASK-$stage-test.json
    [ -f "$out" ] && continue
    echo "== eval $stage ($(date))"
    infravla eval --checkpoint "$R-$stage/policy" --facility large --split test --max-steps "$MAXSTEPS" \
        --repeats "$REPEATS" --out "$out"
done
if [ ! -f "evals/large-$TASK-stage2-probe.json" ]; then
    echo "== probe ($(date))"
    # exit 1 is the shortcut verdict, a result, not a failure of the run
    infravla probe --checkpoint "$R-stage2/policy" --task "$TASK" --facility large \
        --out "evals/large-$TASK-stage2-probe.json" || [ $? -eq 1 ]
fi
echo "== done ($(date))"
