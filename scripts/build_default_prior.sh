#!/usr/bin/env bash
# Build the default prior shipped in the package (ppp_toolkit/data/default_prior.h5).
#
# Imports CMU subjects 01, 35 and 49 (the training split of ../shared/data/README.md) with
# `ppp import-mocap` into a temporary folder, then fits the prior with `ppp fit-prior`.
# Raw mocap is never copied into the repository; only the fitted bundle is written.
#
#   scripts/build_default_prior.sh            # data from $PPP_DATA or ../shared/data
#   PPP=/path/to/ppp scripts/build_default_prior.sh
#
# The bundle's default D and λ are fit-prior's own defaults (ppp_toolkit/priors/fit.py:
# DEFAULT_EXPLAINED gives D = 25 / 20 / 8 on this data, DEFAULT_LAMBDAS = 0.3 / 0 / 0.03),
# tuned for the normalised-DLT holistic triangulation on subject 03 only.
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/.." && pwd)"
DATA="${PPP_DATA:-$ROOT/../shared/data}"
PPP="${PPP:-ppp}"
OUT="${OUT:-$ROOT/ppp_toolkit/data/default_prior.h5}"

HOPS=0,1,2
SUBJECTS="01 35 49"

if [ ! -d "$DATA/cmu-asfamc" ]; then
  echo "build_default_prior: no CMU data at $DATA/cmu-asfamc (set PPP_DATA)" >&2
  exit 1
fi
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

files=()
for s in $SUBJECTS; do
  "$PPP" import-mocap "$DATA/cmu-asfamc/$s" --out "$TMP/s$s.h5"
  files+=("$TMP/s$s.h5")
done
"$PPP" fit-prior "${files[@]}" --hops "$HOPS" --mirror --up z --out "$OUT"
ls -l "$OUT"
