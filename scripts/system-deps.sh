#!/usr/bin/env bash
# Installs the system packages bagbc needs, only when they are missing: a Vulkan driver for
# SAPIEN's renderer. A machine whose GPU driver already gives Vulkan (an NVIDIA ICD) needs
# nothing; a CPU machine needs Mesa's lavapipe >= 24.3 (older lavapipe lacks
# VK_KHR_external_semaphore_fd and SAPIEN fails with "failed to find a rendering device").
# Debian 12 ships 22.3.6, so bookworm-backports is added there; elsewhere apt's candidate version
# must be >= 24.3 (Debian 13's is), or the script explains instead of installing an old one. Without root or sudo it installs nothing and prints the command an
# administrator must run.
#
# BAGBC_SYSDEPS_DRY=1 prints the decision (skip / install / explain) and changes nothing; the
# probes can then be given as BAGBC_PROBE_MESA (installed mesa-vulkan-drivers version, "" for
# none), BAGBC_PROBE_ICD (1: a GPU's Vulkan ICD is installed), BAGBC_PROBE_ROOT (1: root or
# passwordless sudo), BAGBC_PROBE_OS (e.g. debian-12, ubuntu-24.04), BAGBC_PROBE_CANDIDATE (the
# version apt would install): the tests use them.
set -euo pipefail

version_ge() { [ "$(printf '%s\n%s\n' "$2" "$1" | sort -V | head -n1)" = "$2" ]; }

probe_mesa() {
  if [ -n "${BAGBC_PROBE_MESA+x}" ]; then echo "$BAGBC_PROBE_MESA"; return; fi
  command -v dpkg-query >/dev/null 2>&1 || { echo ""; return; }
  dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^[0-9]+://; s/[-+~].*//' || true
}

probe_icd() {
  if [ -n "${BAGBC_PROBE_ICD+x}" ]; then [ "$BAGBC_PROBE_ICD" = 1 ]; return; fi
  ls /usr/share/vulkan/icd.d/nvidia_icd*.json /etc/vulkan/icd.d/nvidia_icd*.json >/dev/null 2>&1
}

probe_root() {
  if [ -n "${BAGBC_PROBE_ROOT+x}" ]; then [ "$BAGBC_PROBE_ROOT" = 1 ]; return; fi
  [ "$(id -u)" -eq 0 ] || { command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; }
}

probe_candidate() {  # the version apt would install
  if [ -n "${BAGBC_PROBE_CANDIDATE+x}" ]; then echo "$BAGBC_PROBE_CANDIDATE"; return; fi
  command -v apt-cache >/dev/null 2>&1 || { echo ""; return; }
  apt-cache policy mesa-vulkan-drivers 2>/dev/null | sed -nE 's/^ *Candidate: *([0-9]+:)?([0-9.]+).*/\2/p' | head -n1
}

probe_os() {
  if [ -n "${BAGBC_PROBE_OS+x}" ]; then echo "$BAGBC_PROBE_OS"; return; fi
  if [ -r /etc/os-release ]; then . /etc/os-release; echo "${ID:-unknown}-${VERSION_ID:-?}"; else echo unknown; fi
}

as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo -n "$@"; fi; }

mesa=$(probe_mesa)
os=$(probe_os)
backports=0
case "$os" in debian-12*) backports=1 ;; esac
if [ "$backports" = 1 ]; then
  cmd="add bookworm-backports to apt's sources, then: apt-get update && apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1"
else
  cmd="apt-get update && apt-get install mesa-vulkan-drivers libvulkan1"
fi

if probe_icd; then
  decision="skip: a GPU's Vulkan driver is installed (SAPIEN renders on it)"
elif [ -n "$mesa" ] && version_ge "$mesa" 24.3; then
  decision="skip: mesa-vulkan-drivers $mesa (lavapipe >= 24.3) is installed"
elif ! command -v apt-get >/dev/null 2>&1 && [ -z "${BAGBC_SYSDEPS_DRY:-}" ]; then
  decision="explain: not a Debian-family system; install a Vulkan driver yourself (CPU: Mesa lavapipe >= 24.3)"
elif ! probe_root; then
  decision="explain: bagbc needs a Vulkan driver (found mesa-vulkan-drivers '${mesa:-none}', no GPU driver); ask an administrator to run: $cmd"
else
  candidate=$(probe_candidate)
  if [ "$backports" = 1 ] || { [ -n "$candidate" ] && version_ge "$candidate" 24.3; }; then
    decision="install: $cmd"
  else
    decision="explain: $os's packages offer mesa-vulkan-drivers '${candidate:-none}', older than the 24.3 lavapipe needs: use a GPU's Vulkan driver, or a newer Mesa from your distribution's backports"
  fi
fi

if [ -n "${BAGBC_SYSDEPS_DRY:-}" ]; then
  echo "$decision"
  exit 0
fi
case "$decision" in
  skip:*) exit 0 ;;
  explain:*) echo "system-deps: ${decision#explain: }" >&2; exit 1 ;;
esac

echo "system-deps: installing the Vulkan driver (mesa-vulkan-drivers >= 24.3; found '${mesa:-none}')"
if [ "$backports" = 1 ]; then
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    as_root tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null <<'SRC'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
  fi
  as_root apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports \
    mesa-vulkan-drivers libvulkan1 >/dev/null
else
  as_root apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
mesa=$(probe_mesa)
if [ -z "$mesa" ] || ! version_ge "$mesa" 24.3; then
  echo "system-deps: mesa-vulkan-drivers is ${mesa:-missing}; SAPIEN needs >= 24.3 to render on the CPU." >&2
  exit 1
fi
echo "system-deps: mesa-vulkan-drivers $mesa"
