#!/usr/bin/env bash
# Installs the system packages bagbc needs, only when they are missing.
#   - A Vulkan driver for SAPIEN's renderer. On a machine without a GPU this is Mesa's lavapipe,
#     which needs Mesa >= 24.3 (older lavapipe lacks VK_KHR_external_semaphore_fd and SAPIEN
#     fails with "failed to find a rendering device"). Debian 12 ships 22.3.6, so the
#     bookworm-backports suite is added for mesa-vulkan-drivers; Debian 13's stock package works.
set -euo pipefail

need_sudo() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

mesa_version() {
  dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^[0-9]+://; s/[-+~].*//'
}

version_ge() { [ "$(printf '%s\n%s\n' "$2" "$1" | sort -V | head -n1)" = "$2" ]; }

if ! command -v dpkg-query >/dev/null 2>&1; then
  echo "system-deps: not a Debian-family system; install a Vulkan driver (Mesa >= 24.3 lavapipe on CPU) yourself." >&2
  exit 0
fi

have=$(mesa_version || true)
if [ -n "$have" ] && version_ge "$have" 24.3 && dpkg-query -W libvulkan1 >/dev/null 2>&1; then
  exit 0
fi

debian_major=$(cut -d. -f1 /etc/debian_version 2>/dev/null || echo 0)
echo "system-deps: installing the Vulkan driver (mesa-vulkan-drivers >= 24.3; found '${have:-none}')"
if [ "$debian_major" = "12" ]; then
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    need_sudo tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null <<'SRC'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
  fi
  need_sudo apt-get update -qq
  need_sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports \
    mesa-vulkan-drivers libvulkan1 >/dev/null
else
  need_sudo apt-get update -qq
  need_sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
have=$(mesa_version || true)
if [ -z "$have" ] || ! version_ge "$have" 24.3; then
  echo "system-deps: mesa-vulkan-drivers is ${have:-missing}; SAPIEN needs >= 24.3 to render on the CPU." >&2
  exit 1
fi
echo "system-deps: mesa-vulkan-drivers $have"
