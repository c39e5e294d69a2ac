#!/usr/bin/env bash
# Fetch the cp312 wheels that benchmarks/gpu.sh installs on the device machine into .whl/.
#
# The device machine has python 3.12 with a CUDA torch, numpy, pyyaml, pillow, imageio and
# packaging, and no package index: what the Dreamer update needs beyond that travels as wheels.
# crafter and antlr4-python3-runtime (omegaconf's parser) ship as source archives only, so their
# wheels are built here (both pure Python).
#
#     benchmarks/gpu_wheels.sh          # then: device run with carry .whl, benchmarks/gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
mkdir -p .whl
PY=${PYTHON:-.venv/bin/python}
PLATFORMS=()
for n in 2_28 2_27 2_24 2_17 2014 1; do
    case $n in 2014) PLATFORMS+=(--platform manylinux2014_x86_64) ;;
        1) PLATFORMS+=(--platform manylinux1_x86_64) ;;
        *) PLATFORMS+=(--platform "manylinux_${n}_x86_64") ;;
    esac
done
"$PY" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    "${PLATFORMS[@]}" -d .whl \
    torchrl==0.14.1 tensordict==0.14.3 hoptorch==0.1.4 pyvers==0.2.3 orjson \
    importlib_metadata==10.2.0 lazy-importer \
    opensimplex ruamel.yaml \
    hydra-core==1.3.8 omegaconf==2.3.1
"$PY" -m pip wheel -q --no-deps -w .whl antlr4-python3-runtime==4.9.3 crafter==1.8.3
du -sh .whl
