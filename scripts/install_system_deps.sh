#!/usr/bin/env bash
# Install the system libraries crawlies needs for headless rendering (EGL on Mesa; llvmpipe on a CPU).
# Idempotent: exits 0 at once when they are present. Installs with apt-get when run as root on
# Debian/Ubuntu; otherwise prints the command to run. Usage: bash scripts/install_system_deps.sh
set -euo pipefail

packages=(libegl1 libgl1 libopengl0 libgl1-mesa-dri libegl-mesa0)
# Shared libraries that PyOpenGL's EGL platform and Mesa's software driver load at run time.
libraries=(libEGL.so.1 libGL.so.1 libOpenGL.so.0 libEGL_mesa.so.0)

missing_packages() {
  local missing=()
  if command -v dpkg-query >/dev/null 2>&1; then
    for p in "${packages[@]}"; do
      if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
      fi
    done
  fi
  echo "${missing[@]:-}"
}

missing_libraries() {
  local missing=()
  if command -v ldconfig >/dev/null 2>&1; then
    local cache
    cache=$(ldconfig -p 2>/dev/null || true)
    for lib in "${libraries[@]}"; do
      grep -q "$lib" <<<"$cache" || missing+=("$lib")
    done
  fi
  echo "${missing[@]:-}"
}

if command -v dpkg-query >/dev/null 2>&1; then
  todo=$(missing_packages)
else
  # Not Debian: judge by the libraries themselves.
  todo=$(missing_libraries)
fi

if [ -z "$todo" ]; then
  exit 0
fi

hint="apt-get install -y --no-install-recommends ${packages[*]}"
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "install_system_deps: installing ${packages[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${packages[@]}" >/dev/null
  exit 0
fi

echo "install_system_deps: headless rendering needs system libraries that are missing: $todo" >&2
if command -v apt-get >/dev/null 2>&1; then
  echo "install them with:  sudo $hint" >&2
else
  echo "on Debian/Ubuntu: $hint; elsewhere install your distribution's EGL and Mesa (DRI) packages" >&2
fi
exit 0
