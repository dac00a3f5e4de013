#!/usr/bin/env bash
# Any start pose, semantic task (issue 36) at a larger budget: the shipped semantic-stage2 continued on
# the mixed-start data for STEPS steps (default 8000; the 2500-step run reached anystart 16.7 %), then
# the anystart and test splits. Every step is skipped when its output exists and training resumes, so
# a killed run, rerun with the same command, picks up where it stopped.
#
#     STEPS=8000 bash scripts/semantic_anystart.sh     # from the repository root
#
# Outputs: data/semantic-dart-mixed, runs/semantic-anystart-STEPS, evals/anystart-STEPS-*.json.
set -euo pipefail
STEPS=${STEPS:-8000}
D=data/semantic-dart-mixed
R=runs/semantic-anystart-$STEPS
mkdir -p evals
ev() {  # ev CHECKPOINT NAME SPLIT [EXTRA ARGS]: one evaluation, written whole or not at all
    [ -f "evals/$2.json" ] && return 0
    echo "== eval $1 on $3 ($(date))"
    infravla eval --checkpoint "$1" --split "$3" ${4:-} --out "evals/$2.json"
}
# `if` rather than `[ -f ] || cmd`: set -e does not stop at a failure on the left of || or &&.
if [ ! -f "$D/.complete" ]; then
    infravla datagen --task semantic --scenes 300 --seed 0 --workers 2 --out "$D" --start mixed \
        --start-jitter-m 0.3 --start-jitter-deg 20 --disturbance 0.5
    touch "$D/.complete"
fi
if [ ! -f "$R/done" ]; then
    infravla train --config semantic-anystart --out "$R" --data "$D" --steps "$STEPS"
    touch "$R/done"
fi
ev "$R/policy" "anystart-$STEPS-anystart" anystart
ev "$R/policy" "anystart-$STEPS-test" test "--max-steps 150 --repeats 2"
echo "== done ($(date))"
