#!/usr/bin/env bash
# Stop the one-node SLURM cluster started by .ci/slurm-up.sh.
#
# Cancels every job first (killing slurmd with jobs running leaves their slurmstepd
# behind), then stops slurmd, slurmctld and munged, each by the PID it was started with.
# Idempotent: does nothing for daemons that are not running. Does nothing at all unless
# /etc/slurm/slurm.conf is the one .ci/slurm-up.sh wrote (its marker line): on a real
# cluster's node it cancels no job and stops no daemon.
set -euo pipefail

DIR="${MEANDER_SLURM_DIR:-/var/tmp/meander-slurm}"

log() { printf 'slurm-down: %s\n' "$*" >&2; }

if ! grep -qxF '# Written by meander .ci/slurm-up.sh: a one-node cluster for tests.' /etc/slurm/slurm.conf 2>/dev/null; then
    log "/etc/slurm/slurm.conf is not the one .ci/slurm-up.sh wrote: nothing to stop"
    exit 0
fi

# stop PIDFILE COMM: TERM the process the PID file names (if it is COMM), wait, KILL.
stop() {
    local pidfile=$1 comm=$2 pid
    [ -s "$pidfile" ] || return 0
    pid=$(cat "$pidfile")
    if [ -d "/proc/$pid" ] && [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$comm" ]; then
        log "stopping $comm ($pid)"
        kill -TERM "$pid" 2>/dev/null || true
        for _ in $(seq 1 50); do
            [ -d "/proc/$pid" ] || break
            sleep 0.1
        done
        if [ -d "/proc/$pid" ]; then
            log "$comm ($pid) still alive: KILL"
            kill -KILL "$pid" 2>/dev/null || true
        fi
    fi
    rm -f "$pidfile"
}

if command -v scancel >/dev/null 2>&1 && scontrol ping 2>/dev/null | grep -q 'is UP'; then
    jobs=$(squeue -h -o '%A' 2>/dev/null || true)
    if [ -n "$jobs" ]; then
        log "cancelling jobs: $(echo $jobs)"
        # shellcheck disable=SC2086
        scancel $jobs || true
        for _ in $(seq 1 100); do
            [ -z "$(squeue -h -o '%A' 2>/dev/null || true)" ] && break
            sleep 0.2
        done
    fi
fi

stop "$DIR/run/slurmd.pid" slurmd
stop "$DIR/run/slurmctld.pid" slurmctld
stop /run/munge/munged.pid munged
log "down"
