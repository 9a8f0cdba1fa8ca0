#!/usr/bin/env bash
# On a GPU machine of this workplace (the tool `device`, carry [".whl", ".gl"]): unpack the EGL libraries and the
# wheels that travel in the tree, then run one part of benchmark/gpu_check.py into $OUT.
#   bash benchmark/gpu_check.sh state      then      bash benchmark/gpu_check.sh pixels
# Prepare here first: python benchmark/gpu_check.py --download, and the .gl debs (README, "GPU check").
set -uo pipefail
part=${1:-state}
out=${OUT:-benchmark/out/gpu}
mkdir -p "$out"
for f in .gl/*.deb; do dpkg -x "$f" /; done
ldconfig
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
    $(python3 benchmark/gpu_check.py --list-wheels "$part") || exit 1
export PYTHONPATH=/tmp/site MUJOCO_GL=egl PYTHONUNBUFFERED=1
python3 -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.get_device_name(0))"
python3 benchmark/gpu_check.py --part "$part" --out "$out" --budget-s "${BUDGET:-300}" 2>&1 | tee "$out/console_$part.log"
