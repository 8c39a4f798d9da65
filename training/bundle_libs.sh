#!/bin/sh
# Copies the shared libraries BINARY links beyond the C runtime (HDF5 and what it pulls in:
# the device machines' image has none of ours) into DIR, for a machine without our system
# packages; run BINARY there with LD_LIBRARY_PATH=DIR. Used by training/pack_device.sh and
# pipeline/gpu/device-check.sh.
#
#   training/bundle_libs.sh BINARY DIR
set -e
[ $# -eq 2 ] || { echo "usage: $0 BINARY DIR" >&2; exit 2; }
mkdir -p "$2"
# The C runtime of the device's own system is newer than ours and stays.
ldd "$1" | awk '/=>/ {print $3}' \
    | grep -v -E '/(libc|libm|libgcc_s|libresolv|libpthread|libdl|librt)\.so' \
    | while read -r lib; do cp -L "$lib" "$2/"; done
