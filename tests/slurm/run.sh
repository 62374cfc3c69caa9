#!/usr/bin/env bash
# Sweeps on a real single-node Slurm (scripts/slurm-up), through scripts/slurm-sweep:
#  1. the heuristic grid (configs/sweep-energy.toml) as a 3-task array, merged and reported: the
#     merge equals the unsharded sweep byte for byte;
#  2. the same with one task cancelled for good: the merge job fails naming the shard and its
#     Slurm task, writes no table; the shard run again as the message says, the merge succeeds;
#  3. a training sweep (tests/slurm/train.toml: 3 MADDPOC points) as a 2-task array; task 0 is
#     requeued (scontrol requeue, as a preemption does) half way through its second job's
#     training; it runs again, reuses its finished job, resumes the killed one from its last
#     checkpoint, and every metrics.csv, eval summary and the merged results equal the
#     unsharded sweep's byte for byte.
# Usage: tests/slurm/run.sh [WORKDIR]   (as root; WORKDIR default: a new folder under /tmp, kept
#        on failure). Needs target/release/airis (built if missing). Skips (exit 0) where Slurm
#        cannot be installed, except with CI=true, where that fails.
set -euo pipefail
cd "$(dirname "$0")/../.."
repo=$PWD
t_start=$(date +%s)
say() { echo "tests/slurm: $*"; }

rc=0
scripts/slurm-up || rc=$?
if [ "$rc" = 3 ]; then
  if [ "${CI:-}" = true ]; then
    say "FAIL: Slurm cannot be installed or started here (scripts/slurm-up exit 3), and CI=true"
    exit 1
  fi
  say "SKIP: Slurm cannot be installed here (scripts/slurm-up exit 3: not root, or no apt-get)"
  exit 0
fi
[ "$rc" = 0 ] || { say "FAIL: scripts/slurm-up exit $rc"; exit 1; }

B=$repo/target/release/airis
if [ ! -x "$B" ]; then
  say "building target/release/airis ..."
  cargo build --release
fi
W=${1:-$(mktemp -d /tmp/airis-slurm.XXXXXX)}
mkdir -p "$W"
W=$(realpath "$W")

fail() {
  say "FAIL: $*"
  for f in "$W"/*/logs/*.log; do
    [ -f "$f" ] && { echo "--- $f"; tail -n 40 "$f"; }
  done
  squeue || true
  tail -n 20 /var/log/slurm/slurmctld.log || true
  say "work folder kept: $W"
  exit 1
}
# The line of `scontrol show job` for a job (or array task) id, or "" once Slurm forgot it.
job() { scontrol -o show job "$1" 2>/dev/null || true; }
field() { job "$1" | tr ' ' '\n' | sed -n "s/^$2=//p" | head -n1; }
# Waits until a job has ended (COMPLETED, FAILED, CANCELLED, …), at most $2 seconds.
wait_end() {
  local t0=$SECONDS st
  while :; do
    st=$(field "$1" JobState)
    case $st in PENDING | RUNNING | CONFIGURING | COMPLETING | REQUEUED | SUSPENDED | "") ;; *) break ;; esac
    [ $((SECONDS - t0)) -le "$2" ] || fail "job $1 still ${st:-unknown} after $2 s"
    sleep 0.5
  done
}
same() {
  cmp -s "$1" "$2" || { diff "$1" "$2" | head -n 20; fail "$2 differs from $1"; }
}
# The merged sweep $1 equals the unsharded sweep $2: rows, sweep files, trajectories, and for
# learned jobs every run's metrics and evaluation.
same_sweep() {
  local f
  for f in results.csv results.json sweep.toml base.toml; do same "$2/$f" "$1/$f"; done
  diff -r "$2/trajectories" "$1/trajectories" >/dev/null || fail "$1/trajectories differ from $2's"
  for f in "$2"/train/*/metrics.csv "$2"/train/*/config.toml "$2"/train/*/eval/*; do
    [ -f "$f" ] && same "$f" "$1/${f#"$2"/}"
  done
  # The periodic evaluations, but for their wall-clock column.
  for f in "$2"/train/*/eval.csv; do
    [ -f "$f" ] || continue
    cmp -s <(no_wall "$f") <(no_wall "$1/${f#"$2"/}") || fail "$1/${f#"$2"/} differs from $f (wall_s aside)"
  done
  return 0
}
no_wall() { awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i != "wall_s") keep[i] = 1 }
  { s = ""; for (i = 1; i <= NF; i++) if (i in keep) s = s $i ","; print s }' "$1"; }
submit() {
  scripts/slurm-sweep "$@" >"$W/submit.out" || fail "scripts/slurm-sweep $*"
  cat "$W/submit.out"
  # shellcheck disable=SC1091
  . "${2}/slurm/jobs.env"
}

# 1. The heuristic grid: three tasks, merge and report.
t=$SECONDS
"$B" sweep --config configs/sweep-energy.toml --out "$W/energy-local" >/dev/null 2>&1
submit configs/sweep-energy.toml "$W/energy" --shards 3 --cpus 1 --time 10
wait_end "$MERGE_JOB" 120
[ "$(field "$MERGE_JOB" JobState)" = COMPLETED ] || fail "merge job $MERGE_JOB: $(field "$MERGE_JOB" JobState)"
same_sweep "$W/energy/merged" "$W/energy-local"
"$B" report "$W/energy-local" --out "$W/energy-local-report" >/dev/null 2>&1
same "$W/energy-local-report/table4.md" "$W/energy/report/table4.md"
say "ok: heuristic grid, 3 tasks, merged = unsharded byte for byte, report written ($((SECONDS - t)) s)"

# 2. A task that fails for good: cancelled before it ran.
t=$SECONDS
submit configs/sweep-energy.toml "$W/fail" --shards 3 --cpus 1 --time 10 --hold
scancel "${ARRAY_JOB}_1"
scontrol release "$ARRAY_JOB"
wait_end "$MERGE_JOB" 120
[ "$(field "$MERGE_JOB" JobState)" = FAILED ] || fail "merge job $MERGE_JOB with shard 1 cancelled: $(field "$MERGE_JOB" JobState), expected FAILED"
grep -q "shard 1/3 did not finish: Slurm task ${ARRAY_JOB}_1" "$W/fail/logs/merge.log" \
  || fail "merge.log does not name shard 1/3 and task ${ARRAY_JOB}_1"
grep -q "$W/fail/shard-1 does not exist" "$W/fail/logs/merge.log" \
  || fail "airis sweep merge does not name $W/fail/shard-1"
[ ! -e "$W/fail/merged/results.csv" ] || fail "a partial table was written: $W/fail/merged/results.csv"
# As the message says: run that shard again, then the merge.
again=$(sbatch --parsable --array=1 "$W/fail/slurm/shard.sbatch")
again=${again%%;*}
merge=$(sbatch --parsable --dependency="afterany:$again" "$W/fail/slurm/merge.sbatch" "$again")
merge=${merge%%;*}
wait_end "$merge" 120
[ "$(field "$merge" JobState)" = COMPLETED ] || fail "merge job $merge after shard 1 ran again: $(field "$merge" JobState)"
same_sweep "$W/fail/merged" "$W/energy-local"
say "ok: a cancelled task stops the merge naming shard 1/3 and ${ARRAY_JOB}_1; run again, merged = unsharded ($((SECONDS - t)) s)"

# The array size defaults to the number of learned jobs (3 here).
submit tests/slurm/train.toml "$W/count" --hold
scancel "$ARRAY_JOB" "$MERGE_JOB"
[ "$SHARDS" = 3 ] || fail "default --shards for tests/slurm/train.toml: $SHARDS, expected 3"

# 3. The training sweep: unsharded on this machine, then two tasks with one requeued half way.
t=$SECONDS
RAYON_NUM_THREADS=1 "$B" sweep --config tests/slurm/train.toml --out "$W/train-local" >"$W/train-local.log" 2>&1 \
  || { tail -n 20 "$W/train-local.log"; fail "unsharded training sweep"; }
t_local=$((SECONDS - t))
t=$SECONDS
submit tests/slurm/train.toml "$W/train" --shards 2 --cpus 1 --time 10
# The runs in job order (the run_dir column, train/KEY).
keys=()
while IFS= read -r k; do keys+=("${k#train/}"); done < <(awk -F, 'NR > 1 { print $NF }' "$W/train-local/results.csv")
[ ${#keys[@]} = 3 ] || fail "expected 3 training runs in $W/train-local/train, found ${keys[*]}"
# Shard 0 runs jobs 0 and 2: requeue it when job 2 has trained a third of its episodes.
episodes=$(sed -n 's/^episodes = //p' tests/slurm/train.toml)
at=$((episodes / 3))
run2=$W/train/shard-0/train/${keys[2]}
done_at() { sed -n 's/.*"episodes_done": *\([0-9]*\).*/\1/p' "$1/checkpoint/state.json" 2>/dev/null | head -n1; }
t0=$SECONDS
until [ "$(done_at "$run2")" -ge "$at" ] 2>/dev/null; do
  [ $((SECONDS - t0)) -le 180 ] || fail "no checkpoint of ${keys[2]} with $at episodes in $run2 after 180 s"
  sleep 0.1
done
scontrol requeue "${ARRAY_JOB}_0"
killed_at=$(done_at "$run2")
[ "$killed_at" -lt "$episodes" ] || fail "${keys[2]} finished ($killed_at episodes) before the requeue"
[ -f "$W/train/shard-0/train/${keys[0]}/eval/summary.json" ] || fail "job 0 of shard 0 had not finished"
t0=$SECONDS
until [ "$(field "${ARRAY_JOB}_0" JobState)" = PENDING ]; do
  [ $((SECONDS - t0)) -le 60 ] || fail "task ${ARRAY_JOB}_0 not pending after the requeue: $(field "${ARRAY_JOB}_0" JobState)"
  sleep 0.2
done
[ ! -f "$run2/eval/summary.json" ] || fail "${keys[2]} was evaluated: the requeue came too late"
say "requeued ${ARRAY_JOB}_0 with ${keys[2]} at episode $killed_at of $episodes ($(field "${ARRAY_JOB}_0" Reason))"
# A requeued job may start again after 120 s (Slurm's job credential lifetime); start it now, but
# only once its processes are gone and a second has passed: slurmd refuses a start in the same
# second as the revocation of the killed run's credential ("Job credential revoked"), and the
# task would then fail instead of running again.
t0=$SECONDS
# (/proc read directly, with no procps on a bare machine; [0] keeps grep from finding itself.)
while grep -qlsaE -- "$W/train/shard-[0]" /proc/[0-9]*/cmdline; do
  [ $((SECONDS - t0)) -le 60 ] || fail "the processes of ${ARRAY_JOB}_0 still run 60 s after the requeue"
  sleep 0.2
done
sleep 2
scontrol update JobId="${ARRAY_JOB}_0" StartTime=now
wait_end "$MERGE_JOB" 300
[ "$(field "$MERGE_JOB" JobState)" = COMPLETED ] || fail "merge job $MERGE_JOB: $(field "$MERGE_JOB" JobState)"
[ "$(field "${ARRAY_JOB}_0" Restarts)" = 1 ] || fail "task ${ARRAY_JOB}_0 restarts: $(field "${ARRAY_JOB}_0" Restarts), expected 1"
log=$W/train/logs/shard-0.log
grep -q "restart 1)" "$log" || fail "$log: no second start (restart 1)"
second=$(sed -n '/restart 1)/,$p' "$log")
grep -q "sweep: ${keys[0]}: finished by an earlier run" <<<"$second" || fail "$log: ${keys[0]} not reused after the requeue"
grep -q "sweep: resume ${keys[2]}" <<<"$second" || fail "$log: ${keys[2]} not resumed after the requeue"
resumed_at=$(sed -n 's/^resuming .* at episode \([0-9]*\) .*/\1/p' <<<"$second" | head -n1)
if ! { [ -n "$resumed_at" ] && [ "$resumed_at" -ge "$killed_at" ] && [ "$resumed_at" -lt "$episodes" ]; }; then
  fail "$log: ${keys[2]} resumed at episode '${resumed_at}', expected ≥ $killed_at and < $episodes"
fi
grep -q "sweep: train ${keys[2]}" <<<"$second" && fail "$log: ${keys[2]} trained from scratch after the requeue"
same_sweep "$W/train/merged" "$W/train-local"
[ -f "$W/train/report/fig6_reward_convergence.png" ] || fail "no Fig. 6 in $W/train/report"
say "ok: training sweep, 2 tasks, ${ARRAY_JOB}_0 requeued at episode $killed_at and resumed at $resumed_at; metrics.csv and merged results = unsharded byte for byte (unsharded $t_local s, Slurm $((SECONDS - t)) s)"

say "all passed in $(($(date +%s) - t_start)) s"
rm -rf "$W"
