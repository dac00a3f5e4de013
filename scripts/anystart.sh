#!/usr/bin/env bash
# Any start pose (issue 36), TASK semantic (the default) or spatial: the task's shipped stage 2
# continued on START's data for STEPS steps with config CONFIG, then the paper's stage 2 on top of it
# (recovery mined from it on the same data: K = 48 semantic, 24 spatial), each evaluated on the
# anystart and test splits. Every step is skipped when its output exists and training resumes, so a
# killed run, rerun with the same command, picks up where it stopped.
#
#     STEPS=2500 CONFIG=semantic-anystart-pose bash scripts/anystart.sh   # from the repository root
#     TASK=spatial STEPS=6000 bash scripts/anystart.sh                    # spatial-stage2, with its pose
#
# (scripts/semantic_anystart.sh is this script with TASK=semantic.)
#
# CONFIG: semantic: semantic-anystart (the default, the paper's inputs; 2500 steps reached anystart
# 16.7 %) or semantic-anystart-pose (the goal token also carries the robot's own pose,
# policy.robot_pose); spatial: spatial-anystart-pose (the default). Stage 2 is semantic-stage2-anystart
# or spatial-stage2, on the continuation's data and recovery set.
# AROUND: where stage 2's recovery data is mined, "snippets" (the paper's rule, the default) or
# "any-start" (only the scenes that start anywhere, each rolled out from its own start); any-start adds
# "-any-start" to the recovery, stage-2 and evaluation names, so both stage 2s sit side by side:
#
#     STEPS=6000 CONFIG=semantic-anystart-pose AROUND=any-start bash scripts/anystart.sh
#
# START: the continuation's data, "mixed" (the default: odd scenes start anywhere, even ones at the
# paper's start, jittered) or "any" (every scene starts anywhere, so twice the wall and shelf-end starts;
# no jitter, as datagen requires); "any" adds "-any" to the run names.
#
# Outputs, RUN being CONFIG-STEPS (START=any: CONFIG-any-STEPS): data/TASK-dart-START, runs/RUN,
# runs/RUN[-any-start]-stage2, evals/RUN-{anystart,test}.json, evals/RUN[-any-start]-stage2-{anystart,test}.json.
set -euo pipefail
TASK=${TASK:-semantic}
case "$TASK" in
    # scenes: the semantic set of the continuation; spatial: the paper-size set (264), whose four-view
    # stem features take about 9 GB (the 528 of the shipped recipe would take 18)
    semantic) SCENES=300; K=48; TESTSTEPS=150; CONFIG=${CONFIG:-semantic-anystart}; STAGE2=semantic-stage2-anystart ;;
    spatial) SCENES=264; K=24; TESTSTEPS=300; CONFIG=${CONFIG:-spatial-anystart-pose}; STAGE2=spatial-stage2 ;;
    *) echo "TASK must be semantic or spatial, got '$TASK'" >&2; exit 2 ;;
esac
STEPS=${STEPS:-8000}
START=${START:-mixed}
case "$START" in
    mixed) D=data/$TASK-dart-mixed; RUN=$CONFIG-$STEPS; JITTER=(--start-jitter-m 0.3 --start-jitter-deg 20) ;;
    any) D=data/$TASK-dart-any; RUN=$CONFIG-any-$STEPS; JITTER=() ;;
    *) echo "START must be mixed or any, got '$START'" >&2; exit 2 ;;
esac
AROUND=${AROUND:-snippets}
case "$AROUND" in
    snippets) S2=$RUN ;;
    any-start) S2=$RUN-any-start ;;
    *) echo "AROUND must be snippets or any-start, got '$AROUND'" >&2; exit 2 ;;
esac
R=runs/$RUN M=runs/$S2  # the stage-1 run, and the prefix of its recovery set and stage 2
mkdir -p evals
ev() {  # ev CHECKPOINT NAME SPLIT [EXTRA ARGS]: one evaluation, written whole or not at all
    [ -f "evals/$2.json" ] && return 0
    echo "== eval $1 on $3 ($(date))"
    infravla eval --checkpoint "$1" --split "$3" ${4:-} --out "evals/$2.json"
}
# `if` rather than `[ -f ] || cmd`: set -e does not stop at a failure on the left of || or &&.
if [ ! -f "$D/.complete" ]; then
    infravla datagen --task "$TASK" --scenes "$SCENES" --seed 0 --workers 2 --out "$D" --start "$START" \
        "${JITTER[@]}" --disturbance 0.5
    touch "$D/.complete"
fi
if [ ! -f "$R/done" ]; then
    infravla train --config "$CONFIG" --out "$R" --data "$D" --steps "$STEPS"
    touch "$R/done"
fi
ev "$R/policy" "$RUN-anystart" anystart
if [ ! -f "$M-recovery/.complete" ]; then
    infravla mine-recovery --checkpoint "$R/policy" --data "$D" --out "$M-recovery" --k "$K" --seed 0 --around "$AROUND"
    touch "$M-recovery/.complete"
fi
if [ ! -f "$M-stage2/done" ]; then
    infravla train --config "$STAGE2" --out "$M-stage2" --data "$D" --init "$R/policy" --recovery "$M-recovery"
    touch "$M-stage2/done"
fi
ev "$M-stage2/policy" "$S2-stage2-anystart" anystart
ev "$M-stage2/policy" "$S2-stage2-test" test "--max-steps $TESTSTEPS --repeats 2"
ev "$R/policy" "$RUN-test" test "--max-steps $TESTSTEPS --repeats 2"
echo "== done ($(date))"
