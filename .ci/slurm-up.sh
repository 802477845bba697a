#!/usr/bin/env bash
# Bring up a real one-node SLURM cluster on this machine (Debian 12, root, no systemd).
#
# Idempotent: running it again when the cluster is up only checks that the node is idle.
# Safe on a real cluster's node: it never touches a SLURM configuration it did not
# write (its own carries the marker line below). Finding one, it says so, changes
# nothing and exits with status 3, on which .ci/test skips the SLURM tests.
# What it does (see shared/notes/slurm-single-node.md for the why of each step):
#   0. refuse (status 3) when a slurm.conf without the marker exists;
#   1. apt-get install slurm-wlm + munge if sbatch is missing;
#   2. create the munge key if missing, start munged as the munge user;
#   3. write /etc/slurm/slurm.conf for this host (node line from `slurmd -C`);
#   4. start slurmctld and slurmd by hand, in the background, keeping their PIDs;
#   5. wait (up to 60 s) until `sinfo` shows the node idle; print logs on failure.
#
# State, spool, PID and log files live under $MEANDER_SLURM_DIR (default
# /var/tmp/meander-slurm). Stop everything with .ci/slurm-down.sh.
set -euo pipefail

DIR="${MEANDER_SLURM_DIR:-/var/tmp/meander-slurm}"
CONF=/etc/slurm/slurm.conf
WAIT_SECONDS="${MEANDER_SLURM_WAIT:-60}"

log() { printf 'slurm-up: %s\n' "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

[ "$(id -u)" -eq 0 ] || die "must run as root"

# 0. A configuration this script did not write is a real cluster's: leave it alone.
MARKER='# Written by meander .ci/slurm-up.sh'
for conf in "$CONF" /etc/slurm-llnl/slurm.conf ${SLURM_CONF:+"$SLURM_CONF"}; do
    if [ -e "$conf" ] && ! grep -qxF "$MARKER: a one-node cluster for tests." "$conf"; then
        log "$conf was not written by this script (no marker line '$MARKER ...'): this looks like a real"
        log "cluster's node, so nothing was changed and no daemon started; the SLURM tests are skipped"
        exit 3
    fi
done

# A PID file names a live process whose command is $2.
alive() {
    local pidfile=$1 comm=$2 pid
    [ -s "$pidfile" ] || return 1
    pid=$(cat "$pidfile")
    [ -d "/proc/$pid" ] || return 1
    [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$comm" ]
}

diagnostics() {
    log "---- diagnostics ----"
    sinfo -N -l 2>&1 || true
    scontrol show node 2>&1 | head -40 || true
    for f in "$DIR"/log/slurmctld.log "$DIR"/log/slurmd.log "$DIR"/log/*.out; do
        [ -f "$f" ] || continue
        log "---- tail $f ----"
        tail -n 30 "$f" >&2 || true
    done
}

# 1. packages
if ! command -v sbatch >/dev/null 2>&1; then
    log "installing slurm-wlm and munge"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi
command -v sbatch >/dev/null 2>&1 || die "sbatch still missing after install"

install -d -m 0755 "$DIR" "$DIR/state" "$DIR/spool" "$DIR/run" "$DIR/log"

# 2. munge
install -d -o munge -g munge -m 0755 /run/munge
install -d -o munge -g munge -m 0700 /var/lib/munge /var/log/munge
if [ ! -s /etc/munge/munge.key ]; then
    log "creating munge key"
    mungekey --create --keyfile=/etc/munge/munge.key
fi
chown munge:munge /etc/munge/munge.key
chmod 0400 /etc/munge/munge.key
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    log "starting munged"
    runuser -u munge -- /usr/sbin/munged
    for _ in $(seq 1 50); do
        munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break
        sleep 0.1
    done
    munge -n | unmunge >/dev/null || die "munge does not work (see /var/log/munge/munged.log)"
fi

# 3. slurm.conf (rewritten only when its content changes)
HOST=$(hostname -s)
NODE_LINE=$(slurmd -C 2>/dev/null | head -n 1)
case "$NODE_LINE" in
    NodeName=*) ;;
    *) die "unexpected 'slurmd -C' output: $NODE_LINE" ;;
esac
# RealMemory moves by a few MB between runs; round it down so the config stays stable
# and the node is never registered with more memory than it has.
if [[ "$NODE_LINE" =~ RealMemory=([0-9]+) ]]; then
    mem=${BASH_REMATCH[1]}
    rounded=$(( mem > 2048 ? (mem / 1024) * 1024 - 512 : mem ))
    NODE_LINE=${NODE_LINE/RealMemory=$mem/RealMemory=$rounded}
fi
NODE_NAME=${NODE_LINE%% *}
NODE_NAME=${NODE_NAME#NodeName=}
# CR_CPU, not CR_Core: on a VM whose two CPUs are one core's two threads, CR_Core gives
# each one-CPU job the whole core, and the tests that need two jobs at once wait forever.
NEW_CONF=$(cat <<EOF
${MARKER}: a one-node cluster for tests.
ClusterName=meander-ci
SlurmctldHost=${HOST}(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ProctrackType=proctrack/pgid
TaskPlugin=task/none
MpiDefault=none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MailProg=/bin/true
ReturnToService=2
SchedulerType=sched/backfill
SchedulerParameters=batch_sched_delay=0
StateSaveLocation=${DIR}/state
SlurmdSpoolDir=${DIR}/spool
SlurmctldPidFile=${DIR}/run/slurmctld.pid
SlurmdPidFile=${DIR}/run/slurmd.pid
SlurmctldLogFile=${DIR}/log/slurmctld.log
SlurmdLogFile=${DIR}/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
${NODE_LINE} NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
)
CONF_CHANGED=0
if [ ! -f "$CONF" ] || [ "$(cat "$CONF")" != "$NEW_CONF" ]; then
    log "writing $CONF"
    install -d -m 0755 /etc/slurm
    printf '%s\n' "$NEW_CONF" > "$CONF"
    CONF_CHANGED=1
fi

# 4. daemons. A changed slurm.conf restarts them: `scontrol reconfigure` does not
# apply every setting (SelectType and its parameters need a restart).
if [ "$CONF_CHANGED" = 1 ]; then
    for daemon in slurmd slurmctld; do
        if alive "$DIR/run/$daemon.pid" "$daemon"; then
            log "slurm.conf changed: restarting $daemon"
            kill "$(cat "$DIR/run/$daemon.pid")" 2>/dev/null || true
            for _ in $(seq 1 100); do
                alive "$DIR/run/$daemon.pid" "$daemon" || break
                sleep 0.1
            done
            if alive "$DIR/run/$daemon.pid" "$daemon"; then die "$daemon did not stop within 10 s"; fi
        fi
    done
fi
if ! alive "$DIR/run/slurmctld.pid" slurmctld; then
    log "starting slurmctld"
    setsid nohup /usr/sbin/slurmctld -D -f "$CONF" >"$DIR/log/slurmctld.out" 2>&1 </dev/null &
    echo $! > "$DIR/run/slurmctld.pid"
fi
# slurmctld must answer before slurmd registers.
for _ in $(seq 1 100); do
    scontrol ping 2>/dev/null | grep -q 'is UP' && break
    sleep 0.2
done
scontrol ping 2>/dev/null | grep -q 'is UP' || { diagnostics; die "slurmctld does not answer"; }

if ! alive "$DIR/run/slurmd.pid" slurmd; then
    log "starting slurmd"
    setsid nohup /usr/sbin/slurmd -D -f "$CONF" >"$DIR/log/slurmd.out" 2>&1 </dev/null &
    echo $! > "$DIR/run/slurmd.pid"
fi

# 5. wait for the node to be idle (or busy with jobs: mixed/allocated also count as up)
deadline=$(( $(date +%s) + WAIT_SECONDS ))
while :; do
    state=$(sinfo -h -N -o '%t' 2>/dev/null | head -n 1 || true)
    case "$state" in
        idle|mix|alloc|comp) break ;;
        down*|drain*|drng*)
            # ReturnToService=2 should handle this; nudge it anyway.
            scontrol update NodeName="$NODE_NAME" State=RESUME 2>/dev/null || true
            ;;
    esac
    if [ "$(date +%s)" -ge "$deadline" ]; then
        diagnostics
        die "node not idle after ${WAIT_SECONDS}s (state: '${state:-none}')"
    fi
    sleep 0.5
done
log "cluster up: node $(sinfo -h -N -o '%N %t %c CPUs')"
