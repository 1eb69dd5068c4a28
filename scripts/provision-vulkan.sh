#!/usr/bin/env bash
# Provisions a Vulkan driver for the tests on Burn's wgpu training backend: where no Vulkan
# driver (ICD) is installed, Mesa's lavapipe, a Vulkan implementation on the CPU, from Debian's
# `mesa-vulkan-drivers` (plus the loader `libvulkan1`) through apt-get. A machine with a GPU
# driver already has an ICD and is left alone.
set -euo pipefail
icds=(/usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json)
have_loader() { ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1'; }
have_icd() { for f in "${icds[@]}"; do [ -e "$f" ] && return 0; done; return 1; }
if have_loader && have_icd; then
  echo "Vulkan: $(ls /usr/share/vulkan/icd.d/ /etc/vulkan/icd.d/ 2>/dev/null | grep json | tr '\n' ' ')"
  exit 0
fi
sudo=""
if [ "$(id -u)" != 0 ]; then
  if command -v sudo >/dev/null; then sudo="sudo"; else
    echo "provision-vulkan: no Vulkan driver and not root; install mesa-vulkan-drivers and libvulkan1" >&2
    exit 1
  fi
fi
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
echo "Vulkan: installed Mesa's lavapipe (mesa-vulkan-drivers, libvulkan1)"
