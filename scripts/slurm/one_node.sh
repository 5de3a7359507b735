#!/bin/bash
# A one-node Slurm on this machine, for trying the scripts in this folder and for their test
# (tests/scripts/test_slurm.py). Run as root, without systemd; Debian: apt-get install -y slurmctld slurmd munge.
#   scripts/slurm/one_node.sh start DIR   # DIR/slurm.conf, state and logs; starts munged, slurmctld, slurmd
#   scripts/slurm/one_node.sh stop DIR    # stops the daemons started from DIR
# Then `export SLURM_CONF=DIR/slurm.conf` and sbatch, squeue, sinfo talk to it. Exit 2: a tool is missing.
set -euo pipefail
cmd=${1:?usage: one_node.sh start|stop DIR}
dir=$(mkdir -p "${2:?usage: one_node.sh start|stop DIR}" && cd "$2" && pwd)
host=$(hostname -s)

stop() {
  for name in slurmd slurmctld; do
    if [[ -f "$dir/$name.pid" ]]; then
      kill "$(cat "$dir/$name.pid")" 2>/dev/null || true
      rm -f "$dir/$name.pid"
    fi
  done
}

if [[ "$cmd" == stop ]]; then
  stop
  exit 0
fi
[[ "$cmd" == start ]] || { echo "one_node.sh: start or stop, got '$cmd'" >&2; exit 2; }
for tool in munged slurmctld slurmd sbatch; do
  command -v "$tool" >/dev/null || { echo "one_node.sh: $tool is missing (apt-get install -y slurmctld slurmd munge)" >&2; exit 2; }
done
[[ $(id -u) == 0 ]] || { echo "one_node.sh: run as root (the daemons run as root here)" >&2; exit 2; }

# munge: a key, its folders, the daemon (once per machine)
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
  mkdir -p /etc/munge /run/munge /var/lib/munge /var/log/munge
  [[ -s /etc/munge/munge.key ]] || dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
  chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge
  chmod 400 /etc/munge/munge.key
  if id munge >/dev/null 2>&1; then
    su -s /bin/sh munge -c "munged --force"
  else
    munged --force
  fi
fi

mem_mb=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
mkdir -p "$dir/state" "$dir/spool" "$dir/log"
cat > "$dir/slurm.conf" <<CONF
ClusterName=erra
SlurmctldHost=$host
SlurmUser=root
SlurmctldPort=${SLURMCTLD_PORT:-6817}
SlurmdPort=${SLURMD_PORT:-6818}
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
ReturnToService=2
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
MpiDefault=none
NodeName=$host CPUs=$(nproc) RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$dir/slurm.conf"
stop
slurmctld -c -f "$SLURM_CONF"  # daemonizes; -c: a clean state
slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
  if sinfo -h -o %t 2>/dev/null | grep -q idle; then
    echo "one node up: export SLURM_CONF=$SLURM_CONF"
    exit 0
  fi
  sleep 1
done
echo "one_node.sh: the node did not come up; logs in $dir/log" >&2
exit 1
