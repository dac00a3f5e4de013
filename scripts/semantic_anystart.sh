#!/usr/bin/env bash
# Any start pose, semantic task (issue 36): scripts/anystart.sh with TASK=semantic, which documents
# CONFIG, STEPS, START and AROUND. Kept so the commands in docs/ run as they did:
#
#     STEPS=6000 CONFIG=semantic-anystart-pose AROUND=any-start bash scripts/semantic_anystart.sh
set -euo pipefail
TASK=semantic exec bash "$(dirname "$0")/anystart.sh"
