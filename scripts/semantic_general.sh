#!/usr/bin/env bash
# The semantic recipe that generalises (issue 36), for one training seed, from nothing to evaluated
# stage 1 and stage 2: data with mixed starts, stage 1 with training phrasings, recovery mining, stage 2,
# then the held-out splits. Every step is skipped when its output exists and training resumes, so a
# killed run, rerun with the same command, picks up where it stopped.
#
#     S=0 bash scripts/semantic_general.sh        # from the repository root; S = training seed
#
# Outputs: data/semantic-dart-mixed, runs/semantic-stage{1,2}-general-sS, evals/general-*-sS-*.json.
set -euo pipefail
S=${S:-0}
D=data/semantic-dart-mixed
R1=runs/semantic-stage1-general-s$S
R2=runs/semantic-stage2-general-s$S
REC=data/semantic-dart-mixed-recovery-s$S
mkdir -p evals
ev() {  # ev CHECKPOINT NAME SPLIT [EXTRA ARGS]: one evaluation, written whole or not at all
    [ -f "evals/$2.json" ] && return 0
    echo "== eval $1 on $3 ($(date))"
    infravla eval --checkpoint "$1" --split "$3" ${4:-} --out "evals/$2.json"
}
[ -f "$D/.complete" ] || {
    infravla datagen --task semantic --scenes 300 --seed 0 --workers 2 --out "$D" --start mixed \
        --start-jitter-m 0.3 --start-jitter-deg 20 --disturbance 0.5 && touch "$D/.complete"; }
[ -f "$R1/done" ] || { infravla train --config semantic-stage1-general --out "$R1" --seed "$S" --data "$D" && touch "$R1/done"; }
ev "$R1/policy" "general-stage1-s$S-phrasing" phrasing "--max-steps 150"
ev "$R1/policy" "general-stage1-s$S-anystart" anystart
ev "$R1/policy" "general-stage1-s$S-test" test "--max-steps 150 --repeats 2"
[ -f "$REC/dataset.json" ] || infravla mine-recovery --checkpoint "$R1/policy" --data "$D" --out "$REC" --k 48 --seed "$S"
[ -f "$R2/done" ] || { infravla train --config semantic-stage2-general --out "$R2" --seed "$S" --data "$D" \
    --init "$R1/policy" --recovery "$REC" && touch "$R2/done"; }
ev "$R2/policy" "general-stage2-s$S-phrasing" phrasing "--max-steps 150"
ev "$R2/policy" "general-stage2-s$S-anystart" anystart
ev "$R2/policy" "general-stage2-s$S-test" test "--max-steps 150 --repeats 4"
ev "$R2/policy" "general-stage2-s$S-blind" phrasing-blind "--max-steps 150"
ev "$R2/policy" "general-stage2-s$S-synonyms" synonyms "--max-steps 150"
ev "$R2/policy" "general-stage2-s$S-synonyms-blind" synonyms-blind "--max-steps 150"
echo "== done ($(date))"
