#!/usr/bin/env bash
# A single-node Slurm on this machine, for tests/test_slurm.py (and by hand): Debian's
# slurm-wlm and munge, a minimal /etc/slurm/slurm.conf (this host is the only node and the
# controller, one partition, proctrack/linuxproc, task/none, no cgroups, no accounting), the
# daemons munged, slurmctld and slurmd started directly (no systemd needed), then it waits
# until `sinfo` shows the node idle and prints one line.
#
# Idempotent: a second run finds everything in place and running and only prints that line;
# with its own configuration in place and its daemons dead it starts them again.  Root only.
#
# It takes over nothing: it refuses (one line on stderr, non-zero exit, nothing changed, not
# even a package installed) wherever Slurm may be someone else's:
#   - SLURM_CONF is set to a path other than the configuration this script writes;
#   - /etc/slurm/slurm.conf exists without the marker line below (a real configuration);
#   - without its configuration, a configless cache exists (/var/spool/slurmd/conf-cache,
#     /run/slurm/conf), a controller answers (`scontrol ping`, `sinfo`), or a slurmd or
#     slurmctld process runs (a configless node: slurmd --conf-server, no local conf).
# `apt-get update` runs only when a package must be installed.  The daemons are left
# running; their logs are /var/log/slurm/*.log and /var/log/munge/munged.log.
#
# SINGLE_NODE_SLURM_CONF=PATH (for testing these refusals only, e.g. with a copy of the
# configuration without its marker, or a path that does not exist) makes PATH the
# configuration it checks, writes and uses (SLURM_CONF=PATH for the Slurm commands) in place
# of /etc/slurm/slurm.conf.
#
# Exit 0 with one line on stdout when the node is idle; non-zero with one line on stderr
# saying why otherwise (the output of the failing command goes to a log named in it).
set -euo pipefail

MARKER="# written by pipeline tests/slurm/single-node.sh (a single-node test Slurm)"
CONF=${SINGLE_NODE_SLURM_CONF:-/etc/slurm/slurm.conf}
LOG=/var/log/pipeline-slurm-single-node.log
#: how long to wait for the node to be idle [s]
IDLE_TIMEOUT_S=${SLURM_IDLE_TIMEOUT_S:-60}

die() {
    echo "single-node Slurm: $*" >&2
    exit 1
}

[ "$(id -u)" -eq 0 ] || die "must run as root (it installs packages and starts daemons)"

# ---------------------------------------------------------------- someone else's Slurm?
# Every check before anything is installed, written, started or killed.
export PATH="$PATH:/usr/sbin:/sbin"
if [ -n "${SLURM_CONF:-}" ] && [ "$SLURM_CONF" != "$CONF" ]; then
    die "refusing: SLURM_CONF=$SLURM_CONF is not this script's configuration $CONF (a real Slurm?)"
fi
if [ -n "${SINGLE_NODE_SLURM_CONF:-}" ]; then
    export SLURM_CONF="$CONF"
fi
ours() { # the configuration is the one this script writes
    [ -f "$CONF" ] && head -n 1 "$CONF" | grep -qxF "$MARKER"
}
daemon_pids() { # pids of the processes named slurmd or slurmctld
    local p comm
    for p in /proc/[0-9]*; do
        comm="$(cat "$p/comm" 2>/dev/null)" || continue
        case "$comm" in slurmd | slurmctld) printf '%s(%s) ' "$comm" "${p#/proc/}" ;; esac
    done
}
if ! ours; then
    if [ -e "$CONF" ]; then
        die "refusing: $CONF exists and was not written by this script (no marker line: a real Slurm configuration)"
    fi
    for d in /var/spool/slurmd/conf-cache /run/slurm/conf; do
        if [ -e "$d" ]; then
            die "refusing: no $CONF but a configless cache $d exists (a configless Slurm node)"
        fi
    done
    if command -v scontrol >/dev/null 2>&1 \
        && timeout 5 scontrol ping 2>/dev/null | grep -q 'is UP'; then
        die "refusing: no $CONF but a Slurm controller answers \`scontrol ping\` (a configless Slurm)"
    fi
    if command -v sinfo >/dev/null 2>&1 && timeout 5 sinfo --noheader >/dev/null 2>&1; then
        die "refusing: no $CONF but \`sinfo\` answers (a configless Slurm)"
    fi
    procs="$(daemon_pids)"
    if [ -n "$procs" ]; then
        die "refusing: no $CONF but Slurm daemons run: ${procs% } (a configless Slurm node?)"
    fi
fi

# ---------------------------------------------------------------- packages
missing=()
for cmd in munged mungekey slurmctld slurmd sinfo; do
    command -v "$cmd" >/dev/null 2>&1 || PATH="$PATH:/usr/sbin:/sbin" command -v "$cmd" \
        >/dev/null 2>&1 || missing+=("$cmd")
done
if [ "${#missing[@]}" -gt 0 ]; then
    command -v apt-get >/dev/null 2>&1 || die "no apt-get to install slurm-wlm and munge (missing: ${missing[*]})"
    echo "== $(date -u +%FT%TZ) apt-get install slurm-wlm munge" >>"$LOG"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update >>"$LOG" 2>&1 || die "apt-get update failed (see $LOG)"
    apt-get install -y --no-install-recommends slurm-wlm munge >>"$LOG" 2>&1 \
        || die "apt-get install slurm-wlm munge failed (see $LOG)"
    for cmd in munged slurmctld slurmd sinfo; do
        command -v "$cmd" >/dev/null 2>&1 || die "$cmd still missing after installing slurm-wlm and munge"
    done
fi

# ---------------------------------------------------------------- munge
if [ ! -s /etc/munge/munge.key ]; then
    install -d -o munge -g munge -m 0700 /etc/munge
    mungekey --create --keyfile=/etc/munge/munge.key >>"$LOG" 2>&1 \
        || dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none \
        || die "cannot create /etc/munge/munge.key (see $LOG)"
    chown munge:munge /etc/munge/munge.key
    chmod 0400 /etc/munge/munge.key
fi
install -d -o munge -g munge -m 0755 /run/munge
install -d -o munge -g munge -m 0700 /var/log/munge /var/lib/munge
if ! munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1; then
    runuser -u munge -- munged >>"$LOG" 2>&1 || die "munged did not start (see $LOG and /var/log/munge/munged.log)"
    for _ in $(seq 50); do
        munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1 && break
        sleep 0.1
    done
    munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1 || die "munged does not answer (see /var/log/munge/munged.log)"
fi

# ---------------------------------------------------------------- slurm.conf
host="$(hostname -s)"
# $CONF is this script's or absent here (anything else was refused above)
{
    # this host as slurmd sees it: CPUs, sockets, cores, threads, RealMemory [MiB]
    node="$(slurmd -C 2>>"$LOG" | head -n 1)"
    case "$node" in
    NodeName=*) ;;
    *) die "slurmd -C did not describe this node (see $LOG)" ;;
    esac
    node="NodeName=$host ${node#NodeName=* }"
    new="$(mktemp)"
    cat >"$new" <<EOF
$MARKER
# Never used on a real cluster: the script writes this file only where none exists.
ClusterName=pipeline-test
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
$node State=UNKNOWN
PartitionName=test Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
    install -d -m 0755 "$(dirname "$CONF")"
    if [ -e "$CONF" ] && cmp -s "$new" "$CONF"; then
        rm -f "$new"
    else
        install -m 0644 "$new" "$CONF"
        rm -f "$new"
        changed=1
    fi
}
install -d -m 0755 /var/spool/slurmctld /var/spool/slurmd /var/log/slurm

# ---------------------------------------------------------------- daemons
running() { # the process of pid file $1 is alive (not a zombie) and is $2
    local pid st
    pid="$(cat "$1" 2>/dev/null)" && [ -n "$pid" ] || return 1
    [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$2" ] || return 1
    read -r _ _ st _ <"/proc/$pid/stat" 2>/dev/null && [ "$st" != Z ]
}
if [ "${changed:-0}" = 1 ]; then # a new configuration: restart what runs with the old one
    for d in slurmd slurmctld; do
        if running "/run/$d.pid" "$d"; then
            kill "$(cat "/run/$d.pid")" || true
            for _ in $(seq 100); do # up to 10 s for it to exit
                running "/run/$d.pid" "$d" || break
                sleep 0.1
            done
            ! running "/run/$d.pid" "$d" || die "$d (pid $(cat "/run/$d.pid")) did not exit within 10 s of a kill"
        fi
    done
fi
if ! running /run/slurmctld.pid slurmctld; then
    slurmctld >>"$LOG" 2>&1 || die "slurmctld did not start (see /var/log/slurm/slurmctld.log)"
fi
if ! running /run/slurmd.pid slurmd; then
    slurmd >>"$LOG" 2>&1 || die "slurmd did not start (see /var/log/slurm/slurmd.log)"
fi

# ---------------------------------------------------------------- the node idle
state=""
deadline=$((SECONDS + IDLE_TIMEOUT_S))
while [ "$SECONDS" -lt "$deadline" ]; do
    state="$(sinfo --noheader --nodes="$host" --format=%T 2>/dev/null | head -n 1 || true)"
    case "$state" in
    idle | mixed | allocated) break ;;
    down* | drain* | fail*) scontrol update NodeName="$host" State=RESUME >>"$LOG" 2>&1 || true ;;
    esac
    sleep 0.5
done
case "$state" in
idle | mixed | allocated) ;;
*) die "node $host is '${state:-not known to sinfo}' after ${IDLE_TIMEOUT_S} s (see /var/log/slurm/slurmctld.log and slurmd.log)" ;;
esac
echo "single-node Slurm up: node $host $state, partition $(sinfo --noheader --format=%R | head -n 1), $(sinfo --noheader --format=%c | head -n 1) CPUs"
