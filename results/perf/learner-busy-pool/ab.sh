#!/bin/bash
# usage: ab.sh A B rounds "extra args" batch...
A=$1; Bn=$2; R=$3; X=$4; shift 4
for B in "$@"; do
  u=$((40960/B)); [ $u -lt 4 ] && u=4; [ $u -gt 100 ] && u=100
  for r in $(seq 1 $R); do
    if [ $((r%2)) = 1 ]; then o="$A $Bn"; else o="$Bn $A"; fi
    for x in $o; do
      t=$(/work/bin/airis-$x bench-learn $X --batch $B --threads 2 --repeats 3 --updates $u | grep -o "[0-9.]* ms per update" | cut -d' ' -f1)
      echo "$B $r $x $t"
    done
  done
done
