#!/usr/bin/env bash
# Fetch, on a machine that reaches PyPI, the wheels that benchmarks/gpu_check.sh installs offline on a
# GPU machine that reaches no package registry: mdcsan's runtime dependencies that the GPU image lacks,
# gymnasium[mujoco] and what it needs, at the versions the project is tested with, for the image's
# Python on manylinux x86_64. The image's own torch (with CUDA), numpy, matplotlib, scikit-learn, tqdm,
# imageio, packaging, cloudpickle, typing-extensions and pytest are used as they are.
#
# Usage: bash benchmarks/gpu_wheels.sh            (into .gpu-wheels/, ignored by git)
#        GPU_WHEELS_PYTHON=3.11 bash benchmarks/gpu_wheels.sh   (for an image with another Python)
#        GPU_WHEELS_DIR=DIR ...   (elsewhere; gpu_check.sh then needs GPU_CHECK_WHEELS=DIR)
# Then copy .gpu-wheels, with the checkout, to the GPU machine.
set -euo pipefail
cd "$(dirname "$0")/.."
py=${GPU_WHEELS_PYTHON:-3.12}  # the GPU image's Python (python3 there is 3.12)
dest=${GPU_WHEELS_DIR:-.gpu-wheels}
limit=$((64 * 1024 * 1024))    # what travels with the checkout: working tree and wheels together
# exactly one version of each: pip refuses an offline install that holds two
wheels=(
  gymnasium==1.4.0 farama-notifications==0.0.6
  mujoco==4.1.0 mujoco-core==4.1.0 mujoco-studio==4.1.0 mujoco-studio-wasm==4.1.0 websockets==17.4
  glfw==2.11.1 pyopengl==4.0.0
)
rm -rf "$dest"
mkdir -p "$dest"
platforms=()
for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64 \
         manylinux_2_5_x86_64 manylinux1_x86_64; do
  platforms+=(--platform "$p")
done
python3 -m pip download -q --no-deps --only-binary=:all: --python-version "$py" --implementation cp \
  "${platforms[@]}" -d "$dest" "${wheels[@]}"
echo "cp${py/./}" > "$dest/PYTHON_TAG"
(cd "$dest" && sha256sum ./*.whl > SHA256SUMS)

wheel_bytes=$(du -cb "$dest" | tail -1 | cut -f1)
tree_bytes=$(git ls-files -z -co --exclude-standard | du -cb --files0-from=- 2>/dev/null | tail -1 | cut -f1)
echo "wheels for cp${py/./} in $dest:"
(cd "$dest" && ls -1 ./*.whl | sed 's|^\./|  |')
awk -v w="$wheel_bytes" -v t="$tree_bytes" 'BEGIN { printf "wheels %.1f MiB + working tree %.1f MiB = %.1f MiB (limit 64 MiB)\n", w / 1048576, t / 1048576, (w + t) / 1048576 }'
if [ $((wheel_bytes + tree_bytes)) -ge "$limit" ]; then
  echo "gpu_wheels: wheels and working tree exceed 64 MiB together: they cannot travel to the GPU machine" >&2
  exit 1
fi
