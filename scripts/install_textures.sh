#!/bin/bash
# Debian packages whose images acesel-pretrain --textures packages uses (pretraining only;
# never needed to map, localize or test). Licences: see docs/encoder.md and
# /usr/share/doc/<package>/copyright after install.
set -euo pipefail
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -q
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends \
    gnome-backgrounds mate-backgrounds plasma-workspace-wallpapers openarena-081-textures
