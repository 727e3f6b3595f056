#!/usr/bin/env bash
# Real CAD chairs from Debian's Sweet Home 3D packages, imported into the chair frame.
#
#   scripts/get_real_chairs.sh DEST [import-meshes options...]
#
# 1. `apt-get download` (no root) the two pinned packages into DEST/debs -- sweethome3d-furniture
#    1.8-1 (five .sh3f furniture libraries) and sweethome3d 7.0.2+dfsg-3 (the application's jar, with
#    its default catalogue) -- and check their sha256 (a file already there with the right sum is kept).
#    apt-get needs package lists that know these versions (Debian 12 "bookworm"); on a machine whose
#    lists are stale or empty run `apt-get update` first (that one needs root).
# 2. `dpkg-deb -x` them into DEST/packages (no root either).
# 3. `anerf import-meshes` on the six catalogues into DEST/chairs: the seats by default (pass
#    --match / --exclude ... to take others), one GLB per chair, index.json and CREDITS.md (most of
#    these chairs are CC-BY 3.0: keep CREDITS.md with anything made of them).
#
# ANERF names the command to run (default: anerf; e.g. ANERF=".venv/bin/python -m anerf.cli").
set -euo pipefail

if [ $# -lt 1 ] || [ "${1#-}" != "$1" ]; then
    echo "usage: $0 DEST [import-meshes options...]" >&2
    exit 2
fi
DEST="$1"
shift
ANERF="${ANERF:-anerf}"

# package=version sha256 file
PACKAGES=(
    "sweethome3d-furniture=1.8-1 3ccb90c63f9525e887a767b9cd5c8b6933b8b6b2973a615a5359ee68a2118668 sweethome3d-furniture_1.8-1_all.deb"
    "sweethome3d=7.0.2+dfsg-3 54bce4394ae763da1ffccff8f025565ce7161dc6934371e07480034ef155c411 sweethome3d_7.0.2+dfsg-3_all.deb"
)

mkdir -p "$DEST/debs" "$DEST/packages"
for line in "${PACKAGES[@]}"; do
    read -r pkg sum file <<<"$line"
    deb="$DEST/debs/$file"
    if [ -f "$deb" ] && echo "$sum  $deb" | sha256sum --check --status; then
        echo "[real-chairs] $file already here, sha256 ok"
    else
        rm -f "$deb"
        echo "[real-chairs] apt-get download $pkg"
        if ! (cd "$DEST/debs" && apt-get download "$pkg"); then
            echo "[real-chairs] apt-get download $pkg failed: the package lists may not know this version;" \
                 "run 'apt-get update' (as root) and try again, or put $file into $DEST/debs by hand" >&2
            exit 1
        fi
        if ! echo "$sum  $deb" | sha256sum --check --status; then
            echo "[real-chairs] $deb: sha256 $(sha256sum "$deb" | cut -d' ' -f1), expected $sum; removed" >&2
            rm -f "$deb"
            exit 1
        fi
        echo "[real-chairs] $file sha256 ok"
    fi
    dpkg-deb -x "$deb" "$DEST/packages"
done

LIBRARIES=("$DEST"/packages/usr/share/sweethome3d/furniture/*.sh3f)
JAR="$DEST/packages/usr/share/sweethome3d/sweethome3d.jar"
[ -f "$JAR" ] && LIBRARIES+=("$JAR")
echo "[real-chairs] importing from ${#LIBRARIES[@]} catalogue(s) into $DEST/chairs"
# shellcheck disable=SC2086  # ANERF may be a command with arguments
$ANERF import-meshes "${LIBRARIES[@]}" --out "$DEST/chairs" "$@"
