#!/bin/sh
# The long CPU training run of the lite model, in one command (resumable: rerun it to continue).
#
#   training/long_run.sh                 # defaults below
#   STEPS=3000 CLIPS=300 training/long_run.sh --minutes 240
#
# 1. extends the simulator cache to CLIPS clips (complete clips are kept, so a rerun only adds);
# 2. trains (or resumes from RUN/checkpoint.pth) for the STEPS-step schedule; extra arguments go
#    to train.py (e.g. --minutes N to stop after N minutes; rerun later to continue);
# 3. exports RUN/lite.safetensors (network.md keys) at the end.
set -e
cd "$(dirname "$0")/.."
SDEVO=${SDEVO:-target/release/sdevo}
CLIPS=${CLIPS:-200}
STEPS=${STEPS:-1500}
RUN=${RUN:-training/runs/lite}
THREADS=${THREADS:-2}
PY=training/.venv/bin/python
"$SDEVO" simulate --training-cache training/cache --clips "$CLIPS" --seed 1 --duration 3 \
    --left-only --threads "$THREADS"
"$PY" training/train.py --cache training/cache --run "$RUN" --size lite --steps "$STEPS" \
    --frames 10 --iters 12 --patches 24 --strides 2,4,4,6 --max-width 240 --max-height 176 \
    --lr 2e-4 --threads "$THREADS" "$@"
"$PY" training/train.py --run "$RUN" --size lite --export "$RUN/lite.safetensors"
