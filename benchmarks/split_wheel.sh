#!/usr/bin/env bash
# Splits a wheel too large for one device call (the tree that travels is limited to 64 MiB)
# into parts that travel one call each, to be joined on the warm machine by the campaign's
# `parts` stage:
#
#   bash benchmarks/split_wheel.sh WHEEL [PART_MB]     # PART_MB defaults to 45
#
# (WHEEL may also be a .tar of wheels, as benchmarks/pack_wheels.py writes: `parts` unpacks it.)
#
# writes .wq/1/, .wq/2/, ... (git-ignored), each holding one part and MANIFEST (the wheel's
# name, its SHA-256 and the number of parts). Then, one device call after the other on the
# same warm machine (each within its idle release):
#
#   run(command="bash benchmarks/campaign.sh parts", carry=[".wq/1"])
#   run(command="bash benchmarks/campaign.sh parts", carry=[".wq/2"])   # ... every part
#   run(command="bash benchmarks/campaign.sh warp-physics $OUT", carry=[".whl"])
#
# `parts` keeps each part in runs/wq/ (ignored outputs stay between calls to a warm machine)
# and joins them into runs/wq/WHEEL once all have come, checking the SHA-256.
set -euo pipefail
wheel=${1:?usage: split_wheel.sh WHEEL [PART_MB]}
part_mb=${2:-45}
if [ ! -f "$wheel" ] || [[ $wheel != *.whl && $wheel != *.tar ]]; then
  echo "not a wheel file (or a .tar of wheels): '$wheel'" >&2
  exit 2
fi
if ! [[ $part_mb =~ ^[1-9][0-9]*$ ]] || [ "$part_mb" -gt 60 ]; then
  echo "PART_MB must be a whole number from 1 to 60 (a call carries 64 MiB in all), got '$part_mb'" >&2
  exit 2
fi
cd "$(dirname "$0")/.."
grep -qx '/.wq/' .git/info/exclude 2>/dev/null || echo /.wq/ >> .git/info/exclude
rm -rf .wq
mkdir -p .wq/all
split -b "${part_mb}M" -d -a 2 "$wheel" .wq/all/part-
parts=(.wq/all/part-*)
name=$(basename "$wheel")
sum=$(sha256sum "$wheel" | cut -d' ' -f1)
for i in "${!parts[@]}"; do
  dir=.wq/$((i + 1))
  mkdir -p "$dir"
  mv "${parts[$i]}" "$dir/"
  printf '%s %s %s\n' "$name" "$sum" "${#parts[@]}" > "$dir/MANIFEST"
done
rmdir .wq/all
echo "$name: ${#parts[@]} parts of at most $part_mb MB in .wq/1 .. .wq/${#parts[@]}"
