#!/bin/sh
# The CPU training recipe of the built-in weights (pipeline/weights/README.md), in one command.
# Resumable: rerun it and each stage continues from its checkpoint (a finished stage is skipped
# by its schedule). About 95 minutes on two idle cores.
#
#   training/long_run.sh                       # cache, three stages, export to OUT
#   S1=350 S2=1400 S3=700 training/long_run.sh # steps per stage
#
# 1. extends the simulator cache to CLIPS clips (complete clips are kept);
# 2. stage 1: DEVO's losses + the displacement loss; stage 2: flow pre-training of the update
#    operator (no BA); stage 3: DEVO's losses + the displacement loss from stage 2's weights;
# 3. exports stage 3 to OUT (default RUN/lite.safetensors).
# (The shipped run's stage 1 had no displacement loss for its first 150 steps; see the card.)
set -e
cd "$(dirname "$0")/.."
SDEVO=${SDEVO:-target/release/sdevo}
CLIPS=${CLIPS:-80}
RUN=${RUN:-training/runs/recipe}
THREADS=${THREADS:-2}
S1=${S1:-350}
S2=${S2:-1400}
S3=${S3:-700}
OUT=${OUT:-$RUN/lite.safetensors}
PY=training/.venv/bin/python
"$SDEVO" simulate --training-cache training/cache --clips "$CLIPS" --seed 1 --duration 3 \
    --left-only --threads "$THREADS"
COMMON="--cache training/cache --size lite --frames 10 --strides 1,2,3,4,5,6 --flow-range 1.0,10 \
    --max-width 240 --max-height 176 --threads $THREADS"
"$PY" training/train.py $COMMON --run "$RUN/stage1" --steps "$S1" --iters 12 --patches 24 \
    --lr 3e-4 --w-delta 0.5
"$PY" training/train.py $COMMON --run "$RUN/stage2" --init "$RUN/stage1/checkpoint.pth" \
    --flow-pretrain --steps "$S2" --iters 4 --patches 48 --lr 1e-3 --ckpt-every 100
"$PY" training/train.py $COMMON --run "$RUN/stage3" --init "$RUN/stage2/checkpoint.pth" \
    --steps "$S3" --structure-steps 0 --iters 12 --patches 24 --lr 2e-4 --w-delta 0.5
"$PY" training/train.py --run "$RUN/stage3" --size lite --export "$OUT"
