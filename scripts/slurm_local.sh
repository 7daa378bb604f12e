#!/usr/bin/env bash
# A single-node SLURM cluster with accounting on this machine (Debian/Ubuntu, as root, no systemd needed),
# to try `hydra/launcher=slurm` end to end and for the `slurm` tests (docs/cluster.md).
#
#   scripts/slurm_local.sh start     install the packages if missing, write the configs, start the daemons
#   scripts/slurm_local.sh stop      stop the daemons this script started (by their pid files)
#   scripts/slurm_local.sh status    which daemons run; sinfo
#
# Idempotent: `start` on a running cluster only checks it; `stop` on a stopped one does nothing.
# The node offers this machine's CPUs and at most SLURM_LOCAL_MEM_MB (8192) MB of memory; one partition,
# `cpu`, the default. Accounting (slurmdbd + MariaDB) is on: submitit reads job states from sacct only.
# State, logs and pid files: $SLURM_LOCAL_DIR (/var/lib/geo_transfer_slurm). The config goes to
# /etc/slurm/slurm.conf, where the SLURM commands find it; an existing config this script did not write
# is left alone and `start` stops with an error.
set -euo pipefail

STATE=${SLURM_LOCAL_DIR:-/var/lib/geo_transfer_slurm}
MEM_MB=${SLURM_LOCAL_MEM_MB:-8192}
CLUSTER=geo_transfer_local
CONF_DIR=/etc/slurm
MARK="# written by geo_transfer scripts/slurm_local.sh"
PACKAGES=(slurm-wlm slurmctld slurmd slurm-client munge slurmdbd mariadb-server)
DAEMONS=(slurmd slurmctld slurmdbd mariadbd munged)   # stop order; start order is the reverse

say() { echo "slurm_local: $*" >&2; }
die() { say "error: $*"; exit 1; }

pidfile() {
  case $1 in
    munged) echo /run/munge/munged.pid ;;
    mariadbd) echo /run/mysqld/mariadbd.pid ;;   # written by the daemon, which runs as user mysql
    *) echo "$STATE/$1.pid" ;;
  esac
}

running() {  # running <daemon>: its pid file names a live process
  local f; f=$(pidfile "$1")
  [[ -s $f ]] && kill -0 "$(cat "$f")" 2>/dev/null
}

wait_for() {  # wait_for <seconds> <what> <command...>
  local n=$1 what=$2; shift 2
  for ((i = 0; i < n * 2; i++)); do
    if "$@" >/dev/null 2>&1; then return 0; fi
    sleep 0.5
  done
  die "$what did not come up within ${n}s (logs: $STATE/log, /run/mysqld/mariadb.log)"
}

install_packages() {
  local missing=()
  for p in "${PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  ((${#missing[@]} == 0)) && return 0
  command -v apt-get >/dev/null || die "packages missing (${missing[*]}) and no apt-get to install them"
  say "installing ${missing[*]}"
  # Post-install scripts try to start the services and are refused without systemd: harmless.
  if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >"$STATE/apt.log" 2>&1; then
    DEBIAN_FRONTEND=noninteractive apt-get update -qq >>"$STATE/apt.log" 2>&1 || true
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >>"$STATE/apt.log" 2>&1 \
      || die "apt-get install ${missing[*]} failed (see $STATE/apt.log)"
  fi
}

write_configs() {
  local host cpus mem
  host=$(hostname -s)
  cpus=$(nproc)
  mem=$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p' | head -1)
  mem=$((mem - 512))  # slurmd drains a node that offers more memory than it finds
  ((mem > MEM_MB)) && mem=$MEM_MB
  if [[ -e $CONF_DIR/slurm.conf ]] && ! grep -qF "$MARK" "$CONF_DIR/slurm.conf"; then
    die "$CONF_DIR/slurm.conf exists and was not written by this script; not touching it"
  fi
  mkdir -p "$CONF_DIR" "$STATE"/{ctld,spool,log}
  cat >"$CONF_DIR/slurm.conf" <<EOF
$MARK
ClusterName=$CLUSTER
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/spool
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/log/slurmctld.log
SlurmdLogFile=$STATE/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
KillWait=5
MinJobAge=30
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
JobAcctGatherType=jobacct_gather/none
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=cpu Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
  cat >"$CONF_DIR/slurmdbd.conf" <<EOF
$MARK
AuthType=auth/munge
DbdHost=localhost
SlurmUser=root
PidFile=$STATE/slurmdbd.pid
LogFile=$STATE/log/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=localhost
StorageUser=slurm
StoragePass=slurm
StorageLoc=slurm_acct_db
EOF
  chmod 600 "$CONF_DIR/slurmdbd.conf"
}

start() {
  [[ $(id -u) == 0 ]] || die "must run as root (it installs packages and starts system daemons)"
  mkdir -p "$STATE"
  install_packages
  write_configs

  if ! running munged; then
    mkdir -p /run/munge && chown munge:munge /run/munge && chmod 755 /run/munge
    runuser -u munge -- munged --force
  fi
  wait_for 10 munged munge -n

  if ! running mariadbd; then
    mkdir -p /run/mysqld && chown mysql:mysql /run/mysqld
    [[ -d /var/lib/mysql/mysql ]] || mariadb-install-db --user=mysql --datadir=/var/lib/mysql >"$STATE/log/mariadb-install.log" 2>&1
    # setsid: the daemon leaves this shell's process group and outlives it, like the SLURM daemons
    setsid mariadbd --user=mysql --datadir=/var/lib/mysql --socket=/run/mysqld/mysqld.sock \
      --pid-file="$(pidfile mariadbd)" --skip-networking --log-error=/run/mysqld/mariadb.log </dev/null >/dev/null 2>&1 &
  fi
  wait_for 30 mariadbd mariadb -e "SELECT 1"
  mariadb -e "CREATE DATABASE IF NOT EXISTS slurm_acct_db; CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY 'slurm';
              GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost'; FLUSH PRIVILEGES;"

  running slurmdbd || slurmdbd
  wait_for 30 slurmdbd sacctmgr -n list cluster
  [[ " $(sacctmgr -n -P list cluster format=cluster | tr "\n" " ") " == *" $CLUSTER "* ]] || sacctmgr -i add cluster "$CLUSTER" >/dev/null

  running slurmctld || slurmctld
  running slurmd || slurmd
  wait_for 60 "the node" bash -c "sinfo -h -o %T | grep -E '^(idle|mixed|allocated)'"
  wait_for 30 sacct sacct -n -X
  say "cluster $CLUSTER up: $(sinfo -h -o '%P %D nodes, %c CPUs, %m MB, %T')"
}

stop() {
  local d f pid
  for d in "${DAEMONS[@]}"; do
    f=$(pidfile "$d")
    [[ -s $f ]] || continue
    pid=$(cat "$f")
    if kill -0 "$pid" 2>/dev/null; then
      kill "$pid"
      for ((i = 0; i < 40; i++)); do kill -0 "$pid" 2>/dev/null || break; sleep 0.25; done
      kill -0 "$pid" 2>/dev/null && kill -9 "$pid"
      say "stopped $d ($pid)"
    fi
    rm -f "$f"
  done
}

status() {
  local d rc=0
  for d in "${DAEMONS[@]}"; do
    if running "$d"; then echo "$d: running ($(cat "$(pidfile "$d")"))"; else echo "$d: stopped"; rc=1; fi
  done
  ((rc == 0)) && sinfo
  return $rc
}

case ${1:-} in
  start) start ;;
  stop) stop ;;
  status) status ;;
  *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
