#!/usr/bin/env bash
# Issue 15: the example batch as a Slurm job array on a one-node Slurm cluster started here (munged, slurmctld and
# slurmd with a generated slurm.conf under a temp folder; installs slurm-wlm and munge from apt when missing).
#  1. `t4d-graph batch graphs/batch/quality.ron --slurm --submit`, wait for the array and the collecting job,
#     then check every case's outputs (`--collect` verifies each report and file digest) and the summary, and
#     that a local `--resume` of the finished batch does nothing, in < 1 s.
#  2. A two-case batch on a fresh cache: scancel array task 1 mid-run (after some of its nodes cooked), check
#     that it left no report, requeue it, wait, and check that its outputs are complete and that every node
#     that had cooked before the kill came from the disk cache on the second attempt (its report.json).
# The daemons are stopped by their PIDs on exit, also when a check fails.
#   .ci/slurm_test.sh [T4D_GRAPH_BINARY]
set -euo pipefail
cd "$(dirname "$0")/.."
repo="$(pwd)"
bin="$(realpath "${1:-target/debug/t4d-graph}")"
manifest="$repo/graphs/batch/quality.ron"
t_start=$(date +%s)

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null
  else
    echo "FAIL: slurm-wlm and munge are not installed (apt-get install slurm-wlm munge)"; exit 1
  fi
fi

work="$(mktemp -d /tmp/t4d-slurm.XXXXXX)"
chmod 755 "$work"
pids=()
cleanup() {
  local rc=$?
  # Jobs first (while slurmctld still runs), then the daemons we started, by PID.
  if [ -n "${SLURM_CONF:-}" ] && [ -f "$work/ctld.pid" ]; then scancel --quiet --user="$(id -un)" 2>/dev/null || true; sleep 1; fi
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  if [ -f "$work/munge/munged.pid" ]; then kill "$(cat "$work/munge/munged.pid")" 2>/dev/null || true; fi
  for p in "${pids[@]}"; do
    for _ in $(seq 1 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$p" 2>/dev/null || true
  done
  if [ "$rc" -ne 0 ]; then
    echo "--- slurmctld log (tail)"; tail -n 20 "$work/log/slurmctld.log" 2>/dev/null || true
    echo "--- slurmd log (tail)"; tail -n 20 "$work/log/slurmd.log" 2>/dev/null || true
  fi
  rm -rf "$work"
  exit "$rc"
}
trap cleanup EXIT
fail() { echo "FAIL: $*"; exit 1; }
command -v python3 >/dev/null || fail "python3 is needed to read the reports"

# --- the cluster -------------------------------------------------------------------------------------------
mkdir -p "$work"/{state,spool,log,munge}
chmod 700 "$work/munge"
head -c 1024 /dev/urandom > "$work/munge/munge.key"
chmod 400 "$work/munge/munge.key"
munged --key-file="$work/munge/munge.key" --socket="$work/munge/munge.sock" \
  --pid-file="$work/munge/munged.pid" --log-file="$work/munge/munged.log" --seed-file="$work/munge/seed" --force
host="$(hostname -s)"
# Ports of our own (a Slurm already running here keeps 6817/6818).
port=$((20000 + RANDOM % 20000))
cat > "$work/slurm.conf" <<CONF
ClusterName=t4dci
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$work/munge/munge.sock
SlurmctldPort=$port
SlurmdPort=$((port + 1))
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
KillWait=2
MinJobAge=600
NodeName=$host CPUs=2 State=UNKNOWN
PartitionName=ci Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$work/slurm.conf"
slurmctld -D -f "$SLURM_CONF" >"$work/log/ctld.out" 2>&1 &
pids+=($!); echo $! > "$work/ctld.pid"
slurmd -D -f "$SLURM_CONF" -N "$host" >"$work/log/d.out" 2>&1 &
pids+=($!)
for _ in $(seq 1 60); do sinfo -h -o %T 2>/dev/null | grep -q idle && break; sleep 0.5; done
sinfo -h -o %T | grep -q idle || fail "the Slurm node did not come up"
echo "slurm: one-node cluster up on $host (slurmctld ${pids[0]}, slurmd ${pids[1]}, munged $(cat "$work/munge/munged.pid"))"

# wait_done SECS JOBID...: until none of the jobs is pending or running.
wait_done() {
  local secs="$1"; shift
  local ids; ids="$(IFS=,; echo "$*")"
  for _ in $(seq 1 "$((secs * 2))"); do
    [ -z "$(squeue -h -j "$ids" -o %i 2>/dev/null)" ] && return 0
    sleep 0.5
  done
  squeue; fail "jobs $ids still not done after $secs s"
}
submit() { # submit OUT CACHE MANIFEST: sets jid and cid
  "$bin" batch "$3" --out "$1" --cache-dir "$2" --slurm --submit > "$work/submit.txt"
  jid="$(awk '/^array job:/ {print $3}' "$work/submit.txt")"
  cid="$(awk '/^collect job:/ {print $3}' "$work/submit.txt")"
  [ -n "$jid" ] && [ -n "$cid" ] || { cat "$work/submit.txt"; fail "no job ids from --slurm --submit"; }
}

# --- 1. the example batch as a job array ------------------------------------------------------------------
out1="$work/out1" cache1="$work/cache1"
t0=$(date +%s)
submit "$out1" "$cache1" "$manifest"
n="$(grep -c '^#SBATCH --array' "$out1/slurm/array.sbatch")"
[ "$n" -eq 1 ] || fail "array.sbatch has no --array line"
grep -q -- '--dependency\|afterany' "$out1/slurm/array.sbatch" || fail "array.sbatch does not say how to collect"
echo "submitted the example batch: array job $jid, collect job $cid"
wait_done 1500 "$jid" "$cid"
echo "array and collect jobs done in $(( $(date +%s) - t0 )) s"
bad="$(scontrol -o show job "$jid" | grep -v 'ExitCode=0:0' | grep -o 'JobId=[0-9]* ArrayJobId=[0-9]* ArrayTaskId=[0-9]*' || true)"
[ -z "$bad" ] || fail "array tasks that did not exit 0: $bad"
scontrol -o show job "$cid" | grep -q 'JobState=COMPLETED' || fail "the collect job did not complete: $(scontrol -o show job "$cid")"
cases="$(($(wc -l < "$out1/summary.csv") - 1))"
ok="$(awk -F, 'NR > 1 && $2 == "ok"' "$out1/summary.csv" | wc -l)"
[ "$cases" -ge 6 ] && [ "$ok" -eq "$cases" ] || { cat "$out1/summary.csv"; fail "summary: $ok of $cases cases ok"; }
[ -s "$out1/summary.md" ] && [ -s "$out1/plot.png" ] || fail "summary.md or plot.png missing"
for d in $(awk -F, 'NR > 1 {print $1}' "$out1/summary.csv"); do
  [ -s "$out1/$d/report.json" ] || fail "case $d: no report.json"
  ls "$out1/logs/${jid}_"*.out >/dev/null || fail "no per-task logs"
done
"$bin" batch "$manifest" --out "$out1" --collect -q >/dev/null || fail "--collect: not every case is complete and valid"
echo "ok: $cases cases, every output and report valid, summary.csv/md and plot.png written by the collect job"
# A local --resume of the finished batch does nothing, in < 1 s.
t0=$(date +%s.%N)
"$bin" batch "$manifest" --out "$out1" --cache-dir "$cache1" --resume > "$work/resume.txt"
secs=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.3f", b - a }')
grep -q "0 case(s) run, 0 failed, $cases skipped" "$work/resume.txt" || { cat "$work/resume.txt"; fail "--resume ran cases"; }
awk -v s="$secs" 'BEGIN { exit !(s < 1.0) }' || fail "--resume with nothing to do took $secs s"
echo "ok: --resume of the finished batch did nothing in $secs s"

# --- 2. scancel one array task mid-run, requeue it ---------------------------------------------------------
m2="$work/two.ron"
cat > "$m2" <<RON
(
    graph: "$repo/graphs/eval.ron",
    set: ["source.path=$repo/data/fox/Fox.glb", "target.path=$repo/data/fox/Fox.glb", "source.frames=20", "target.frames=20"],
    slurm: (cpus_per_task: 1, time: "00:20:00"),
    cases: [
        (id: "walk", set: ["render.azimuth_deg=90"]),
        (id: "run", set: ["source.clip=Run", "target.clip=Run", "render.azimuth_deg=60"]),
    ],
)
RON
out2="$work/out2" cache2="$work/cache2"
submit "$out2" "$cache2" "$m2"
log="$out2/logs/${jid}_1.out"
# Kill it once the capture is back-projected (NICP, the longest node, is next).
for _ in $(seq 1 1800); do
  if [ -f "$log" ] && grep -q 'node `backproject` cooked' "$log"; then break; fi
  sleep 0.1
done
grep -q 'node `backproject` cooked' "$log" 2>/dev/null || fail "task ${jid}_1 never got to back-projection"
grep -q '] ok in' "$log" && fail "task ${jid}_1 finished before it could be cancelled"
scancel "${jid}_1"
for _ in $(seq 1 100); do
  scontrol -o show job "${jid}_1" | grep -q 'JobState=CANCELLED' && break; sleep 0.2
done
scontrol -o show job "${jid}_1" | grep -q 'JobState=CANCELLED' || fail "task ${jid}_1 not cancelled"
[ ! -e "$out2/run/report.json" ] || fail "the cancelled task left a report"
before="$(grep -o 'node `[a-z]*` cooked' "$log" | awk -F'`' '{print $2}' | sort -u)"
echo "cancelled ${jid}_1 mid-run after nodes: $(echo $before)"
wait_done 600 "$cid"
scontrol requeue "${jid}_1"
scontrol update JobId="${jid}_1" StartTime=now >/dev/null 2>&1 || true
cid2="$(sbatch --parsable --dependency=afterany:"$jid" "$out2/slurm/collect.sbatch")"
wait_done 900 "$jid" "$cid2"
scontrol -o show job "${jid}_1" | grep -q 'Restarts=1' || fail "task ${jid}_1 was not requeued"
scontrol -o show job "${jid}_1" | grep -q 'ExitCode=0:0' || fail "task ${jid}_1 failed after the requeue"
grep -q 'restart 1' "$log" || fail "the log has no second attempt"
"$bin" batch "$m2" --out "$out2" --collect -q >/dev/null || fail "after the requeue, not every case is complete"
[ "$(awk -F, 'NR > 1 && $2 == "ok"' "$out2/summary.csv" | wc -l)" -eq 2 ] || { cat "$out2/summary.csv"; fail "collected summary"; }
reused=0
for node in $before; do
  st="$(python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); print([n["status"] for n in r["nodes"] if n["id"]==sys.argv[2]][0])' "$out2/run/report.json" "$node")"
  [ "$st" = "cached (disk)" ] || fail "node $node cooked before the kill but was '$st' after the requeue"
  reused=$((reused + 1))
done
[ "$reused" -gt 0 ] || fail "no node to reuse"
computed="$(python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); print(" ".join(n["id"] for n in r["nodes"] if n["status"]=="computed"))' "$out2/run/report.json")"
echo "ok: requeued ${jid}_1 completed; $reused node(s) from the disk cache ($(echo $before)), computed again: $computed"
echo "slurm test passed in $(( $(date +%s) - t_start )) s"
