#!/usr/bin/env bash
# Headless rendering without a GPU: installs Mesa's CPU Vulkan driver (lavapipe) when missing and
# exports what the Vulkan loader and Mesa want. Source it: `source launch-free-scripts/env-render.sh`.
# Idempotent; safe to source repeatedly. Installing needs root (CI runs as root); without root it
# only prints what to install.
#
# The renderer also works without this script once lavapipe is installed: the Vulkan loader
# scans /usr/share/vulkan/icd.d by default. Exporting VK_ICD_FILENAMES just pins lavapipe (and
# skips probing the Intel/Radeon ICDs that the same Debian package ships).

_metapose_lvp_json() {
    local f
    for f in /usr/share/vulkan/icd.d/lvp_icd.x86_64.json /usr/share/vulkan/icd.d/lvp_icd.*.json; do
        [ -f "$f" ] && { echo "$f"; return 0; }
    done
    if command -v dpkg >/dev/null 2>&1; then
        dpkg -L mesa-vulkan-drivers 2>/dev/null | grep -m1 'lvp_icd.*\.json$' && return 0
    fi
    return 1
}

if ! _metapose_lvp_json >/dev/null || ! ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1'; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        echo "env-render.sh: installing mesa-vulkan-drivers libvulkan1 (lavapipe)" >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
            mesa-vulkan-drivers libvulkan1 >&2 \
            || { apt-get update >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y \
                 --no-install-recommends mesa-vulkan-drivers libvulkan1 >&2; }
    else
        echo "env-render.sh: lavapipe missing; as root run: apt-get install -y mesa-vulkan-drivers libvulkan1" >&2
    fi
fi

if _lvp="$(_metapose_lvp_json)"; then
    export VK_ICD_FILENAMES="$_lvp"
    export VK_DRIVER_FILES="$_lvp"   # the newer loader's name for the same thing
fi
unset _lvp
unset -f _metapose_lvp_json

if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    export XDG_RUNTIME_DIR="/tmp/xdg-runtime-$(id -u)"
fi
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
