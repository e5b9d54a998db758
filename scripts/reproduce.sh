#!/usr/bin/env bash
# Reproduce both shipped checkpoints from an empty machine (README "Reproduce the shipped
# checkpoints"; ~4 h 50 min on this project's 2-core CPU machine). Every step resumes: rerun the
# script after an interruption and it goes on where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
nmr collect --out data/nmr-train-v3 --episodes 144 --town-seeds train --seed 0
nmr collect --out data/nmr-val-v2 --episodes 10 --town-seeds val --seed 1
resume() { [ -f "runs/train/$1/last.pt" ] && echo --resume || true; }
[ -f runs/train/nmr-v4/model.pt ] ||
  nmr train --model nmr --seed 1 --precision bf16 --run-name nmr-v4 $(resume nmr-v4)
nmr calibrate --ckpt runs/train/nmr-v4/model.pt --out runs/ckpt/nmr-v4.pt
nmr dagger --model nmr --rounds 1 --init runs/ckpt/nmr-v4.pt
cp runs/dagger/nmr-r1.pt nmr_agent/checkpoints/nmr.pt
[ -f runs/train/planar-v4/model.pt ] ||
  nmr train --model planar --seed 1 --precision bf16 --run-name planar-v4 $(resume planar-v4)
nmr calibrate --ckpt runs/train/planar-v4/model.pt --out nmr_agent/checkpoints/planar.pt
