#!/usr/bin/env bash
# Simulated machines on one computer, for running armada across hosts without a second
# computer (and for the multi-host tests, tests/src/hosts.rs).
#
# A host is a Linux network namespace plus a mount namespace of its own with fresh tmpfs
# at /dev/shm and /tmp/iceoryx2, so that nothing passes between two hosts (nor between a
# host and the real machine) except over the network: no shared memory, no iceoryx2
# service files. The hosts of one PREFIX form a star: the first host is joined to every
# other host by a veth pair of its own; nothing else has an address, there are no default
# routes, and no interface is left in the real machine's namespace.
set -euo pipefail
shopt -s inherit_errexit

readonly STATE_ROOT=/run/armada-hosts
readonly DEFAULT_SUBNET=10.77

usage() {
  cat <<EOF
Usage: sudo $0 COMMAND ...

  up [--subnet A.B] PREFIX NAME...   create hosts PREFIX-NAME (at least two names)
  exec PREFIX NAME -- CMD [ARGS...]  run CMD inside host NAME (its exit status, its signals)
  addr PREFIX NAME [PEER]            NAME's address on the pair that joins it to PEER
  link PREFIX NAME down|up           take NAME's end of its pair(s) down or up again
  down PREFIX                        kill everything in the hosts and remove them
  list                               the PREFIXes that are up

Network: the first NAME is the hub. The pair joining it to the i-th other NAME
(i = 1, 2, ...) is A.B.i.0/24: the hub has A.B.i.1, the other host A.B.i.2 (A.B is
$DEFAULT_SUBNET unless --subnet says otherwise). Inside a host its end of the pair to
host X is the interface to-X. Only hosts on one pair reach each other: the hub forwards
nothing. The hosts of different PREFIXes share no link (nor with the real machine), so
two PREFIXes with the same subnet can be up at once.

up and link up return once the pairs carry traffic.
exec: CMD starts in the current folder (that path inside the host: the same files,
except below /dev/shm and /tmp/iceoryx2).
addr: PEER is the hub by default, and the second NAME for the hub itself.
link: for the hub, all of its ends at once.
down: every process inside the hosts is killed (SIGKILL); their /dev/shm and
/tmp/iceoryx2 go with them.

PREFIX is 1-16 of [a-z0-9-], NAME 1-12 of [a-z0-9-] (interface names are at most 15
bytes). Each host is held by a process (sleep infinity) inside it, whose pid is in
$STATE_ROOT/PREFIX/NAME.pid: \`nsenter -t PID -m -n\` enters the host too.

Example:
  sudo $0 up demo a b
  sudo $0 exec demo a -- ip -brief addr          # lo and to-b with 10.77.1.1
  sudo $0 exec demo b -- ip route get "\$($0 addr demo a)"   # via to-a
  sudo $0 down demo
EOF
}

die() {
  echo "hosts.sh: $*" >&2
  exit 1
}

need_root() {
  [ "$(id -u)" -eq 0 ] || die "must run as root (network and mount namespaces): sudo $0 $*"
  local p
  for p in ip nsenter unshare mount; do
    command -v "$p" >/dev/null 2>&1 ||
      die "$p is missing (Debian: apt-get install iproute2 util-linux mount)"
  done
}

check_prefix() {
  [[ $1 =~ ^[a-z0-9-]{1,16}$ ]] || die "PREFIX \`$1\` is not 1-16 of [a-z0-9-]"
}

check_name() {
  [[ $1 =~ ^[a-z0-9-]{1,12}$ ]] || die "host NAME \`$1\` is not 1-12 of [a-z0-9-]"
}

# Reads the hosts of PREFIX (HOSTS, the hub first) and their SUBNET from its state folder.
load() {
  local dir="$STATE_ROOT/$1"
  [ -f "$dir/hosts" ] && [ -f "$dir/subnet" ] || die "no hosts with PREFIX $1 are up (no $dir)"
  mapfile -t HOSTS <"$dir/hosts"
  SUBNET=$(cat "$dir/subnet")
}

# The index of NAME among HOSTS (0 for the hub), in INDEX.
index_of() {
  local i
  for i in "${!HOSTS[@]}"; do
    if [ "${HOSTS[$i]}" = "$1" ]; then
      INDEX=$i
      return
    fi
  done
  die "there is no host $1 (the hosts: ${HOSTS[*]})"
}

# The pid of the holder of host NAME of PREFIX (HOSTS loaded), after checking that it
# still holds that host's network namespace, in HOLDER.
holder_of() {
  local pidfile="$STATE_ROOT/$1/$2.pid"
  index_of "$2"
  [ -f "$pidfile" ] || die "host $2 of $1 has no holder ($pidfile is missing)"
  HOLDER=$(cat "$pidfile")
  [ "$(stat -L -c %i "/proc/$HOLDER/ns/net" 2>/dev/null)" = "$(stat -c %i "/run/netns/$1-$2" 2>/dev/null)" ] ||
    die "the holder of host $2 of $1 (pid $HOLDER) is gone; run: $0 down $1"
}

# Writes 1 to /proc/sys/net/ipv6/conf/IFACE/disable_ipv6 inside namespace NS, if the
# kernel has IPv6: the pairs carry IPv4 only, loopback keeps ::1.
no_ipv6_on() {
  nsenter --net="/run/netns/$1" -- sh -c \
    "[ ! -e /proc/sys/net/ipv6/conf/$2 ] || echo 1 > /proc/sys/net/ipv6/conf/$2/disable_ipv6"
}

# Starts the holder of host NAME of PREFIX: in the host's network namespace, a new
# private mount namespace with fresh tmpfs at /dev/shm and /tmp/iceoryx2 (and sysfs of
# this network namespace at /sys); it writes its pid once these are mounted and then
# sleeps until it is killed. Waits (5 s at most) for the pid.
start_holder() {
  local prefix=$1 name=$2 dir="$STATE_ROOT/$1"
  local pidfile="$dir/$name.pid"
  setsid nsenter --net="/run/netns/$prefix-$name" -- \
    unshare --mount --propagation private -- \
    bash -c 'set -e
      mkdir -p /dev/shm /tmp/iceoryx2
      mount -t tmpfs -o mode=1777 tmpfs /dev/shm
      mount -t tmpfs -o mode=1777 tmpfs /tmp/iceoryx2
      # sysfs of this network namespace, for tools that read /sys/class/net (optional).
      mount -t sysfs sysfs /sys 2>/dev/null || true
      echo $$ > "$1.tmp" && mv "$1.tmp" "$1"
      exec sleep infinity' holder "$pidfile" </dev/null >/dev/null 2>&1 &
  local waited=0
  until [ -f "$pidfile" ]; do
    kill -0 $! 2>/dev/null || [ -f "$pidfile" ] ||
      die "the holder of host $name did not start (mounting tmpfs in a new mount namespace failed)"
    [ "$waited" -lt 100 ] || die "the holder of host $name did not start within 5 s"
    sleep 0.05
    waited=$((waited + 1))
  done
}

# Waits (5 s at most) until interface IFACE of namespace NS carries traffic: until the
# kernel has seen the carrier of both ends, a veth drops what it is given.
wait_running() {
  local waited=0
  until ip -n "$1" -o link show dev "$2" | grep -q 'state UP'; do
    [ "$waited" -lt 250 ] || die "$2 in $1 is not up within 5 s"
    sleep 0.02
    waited=$((waited + 1))
  done
}

cmd_up() {
  local subnet=$DEFAULT_SUBNET
  if [ "${1:-}" = "--subnet" ]; then
    subnet=${2:-}
    shift 2 || true
  fi
  [[ $subnet =~ ^([0-9]{1,3})\.([0-9]{1,3})$ ]] && [ "${BASH_REMATCH[1]}" -le 255 ] &&
    [ "${BASH_REMATCH[2]}" -le 255 ] || die "--subnet \`$subnet\` is not A.B (two numbers 0-255)"
  [ $# -ge 3 ] || die "up needs a PREFIX and at least two host NAMEs (see: $0)"
  local prefix=$1
  shift
  check_prefix "$prefix"
  [ $# -le 255 ] || die "at most 255 hosts (one hub and 254 pairs)"
  local n seen=" "
  for n in "$@"; do
    check_name "$n"
    [[ $seen != *" $n "* ]] || die "host NAME $n is given twice"
    seen+="$n "
    [ ! -e "/run/netns/$prefix-$n" ] || [ -e "$STATE_ROOT/$prefix" ] ||
      die "network namespace $prefix-$n exists already"
  done
  mkdir -p "$STATE_ROOT"
  mkdir "$STATE_ROOT/$prefix" 2>/dev/null || die "hosts with PREFIX $prefix are up already (run: $0 down $prefix)"
  printf '%s\n' "$@" >"$STATE_ROOT/$prefix/hosts"
  echo "$subnet" >"$STATE_ROOT/$prefix/subnet"
  # Whatever fails from here on, nothing stays behind.
  # shellcheck disable=SC2064
  trap "cmd_down $prefix >/dev/null 2>&1 || true" EXIT

  local hub=$1 i=0
  for n in "$@"; do
    ip netns add "$prefix-$n"
    ip -n "$prefix-$n" link set lo up
    nsenter --net="/run/netns/$prefix-$n" -- sh -c 'echo 0 > /proc/sys/net/ipv4/ip_forward'
  done
  shift
  for n in "$@"; do
    i=$((i + 1))
    # Both ends are created inside their namespaces: nothing appears in the real
    # machine's namespace, not even for a moment.
    ip link add "to-$n" netns "$prefix-$hub" type veth peer name "to-$hub" netns "$prefix-$n"
    no_ipv6_on "$prefix-$hub" "to-$n"
    no_ipv6_on "$prefix-$n" "to-$hub"
    ip -n "$prefix-$hub" addr add "$subnet.$i.1/24" dev "to-$n"
    ip -n "$prefix-$n" addr add "$subnet.$i.2/24" dev "to-$hub"
    ip -n "$prefix-$hub" link set "to-$n" up
    ip -n "$prefix-$n" link set "to-$hub" up
  done
  for n in "$@"; do
    wait_running "$prefix-$hub" "to-$n"
    wait_running "$prefix-$n" "to-$hub"
  done
  for n in "$hub" "$@"; do
    start_holder "$prefix" "$n"
  done
  trap - EXIT
}

cmd_exec() {
  [ $# -ge 4 ] && [ "$3" = "--" ] || die "usage: $0 exec PREFIX NAME -- CMD [ARGS...]"
  load "$1"
  holder_of "$1" "$2"
  shift 3
  exec nsenter -t "$HOLDER" -m -n --wd="$PWD" -- "$@"
}

cmd_addr() {
  [ $# -eq 2 ] || [ $# -eq 3 ] || die "usage: $0 addr PREFIX NAME [PEER]"
  load "$1"
  local name=$2 peer=${3:-} i j
  index_of "$name"
  i=$INDEX
  if [ -z "$peer" ]; then
    if [ "$i" -eq 0 ]; then peer=${HOSTS[1]}; else peer=${HOSTS[0]}; fi
  fi
  index_of "$peer"
  j=$INDEX
  if [ "$i" -eq 0 ] && [ "$j" -ne 0 ]; then
    echo "$SUBNET.$j.1"
  elif [ "$j" -eq 0 ] && [ "$i" -ne 0 ]; then
    echo "$SUBNET.$i.2"
  else
    die "no pair joins $name and $peer (only the hub ${HOSTS[0]} has a pair with each other host)"
  fi
}

cmd_link() {
  [ $# -eq 3 ] && { [ "$3" = up ] || [ "$3" = down ]; } || die "usage: $0 link PREFIX NAME down|up"
  load "$1"
  local prefix=$1 name=$2 state=$3 hub h
  hub=${HOSTS[0]}
  index_of "$name"
  if [ "$INDEX" -ne 0 ]; then
    ip -n "$prefix-$name" link set "to-$hub" "$state"
  else
    for h in "${HOSTS[@]:1}"; do
      ip -n "$prefix-$hub" link set "to-$h" "$state"
    done
  fi
  [ "$state" = up ] || return 0
  for h in "${HOSTS[@]:1}"; do
    if [ "$INDEX" -eq 0 ] || [ "$h" = "$name" ]; then
      wait_running "$prefix-$hub" "to-$h"
      wait_running "$prefix-$h" "to-$hub"
    fi
  done
}

# Every process in the network namespace NS or in the mount namespace of holder PID.
pids_in() {
  local ns=$1 holder=$2 mnt p
  ip netns pids "$ns" 2>/dev/null || true
  [ -n "$holder" ] || return 0
  mnt=$(stat -L -c %i "/proc/$holder/ns/mnt" 2>/dev/null) || return 0
  # One stat for all processes: "<inode of the mount namespace> /proc/<pid>/ns/mnt".
  stat -L -c '%i %n' /proc/[0-9]*/ns/mnt 2>/dev/null |
    awk -v ino="$mnt" '$1 == ino { split($2, part, "/"); print part[3] }' || true
}

# Whether process PID exists and is not a zombie.
alive() {
  local state
  state=$(sed -n 's/^State:[[:space:]]*\([A-Z]\).*/\1/p' "/proc/$1/status" 2>/dev/null) || return 1
  [ -n "$state" ] && [ "$state" != Z ] && [ "$state" != X ]
}

cmd_down() {
  [ $# -eq 1 ] || die "usage: $0 down PREFIX"
  local prefix=$1 dir="$STATE_ROOT/$1" n pid all=() hosts=()
  check_prefix "$prefix"
  [ -d "$dir" ] || return 0
  [ -f "$dir/hosts" ] && mapfile -t hosts <"$dir/hosts"
  for n in "${hosts[@]}"; do
    pid=$(cat "$dir/$n.pid" 2>/dev/null || true)
    # shellcheck disable=SC2207
    all+=($(pids_in "$prefix-$n" "$pid") $pid)
  done
  if [ ${#all[@]} -gt 0 ]; then
    kill -KILL "${all[@]}" 2>/dev/null || true
    # They are gone once the kernel has torn them down (2 s at most).
    local waited=0 p left
    while [ "$waited" -lt 40 ]; do
      left=0
      for p in "${all[@]}"; do
        if alive "$p"; then left=1; break; fi
      done
      [ "$left" -eq 1 ] || break
      sleep 0.05
      waited=$((waited + 1))
    done
  fi
  for n in "${hosts[@]}"; do
    # Deleting the hub's ends removes the pairs at once, even from a namespace that some
    # process still holds.
    if [ "$n" = "${hosts[0]}" ]; then
      local h
      for h in "${hosts[@]:1}"; do
        ip -n "$prefix-$n" link del "to-$h" 2>/dev/null || true
      done
    fi
    ip netns del "$prefix-$n" 2>/dev/null || true
  done
  rm -rf "$dir"
}

cmd_list() {
  [ -d "$STATE_ROOT" ] || return 0
  local d
  for d in "$STATE_ROOT"/*/; do
    [ -d "$d" ] && basename "$d"
  done
  return 0
}

main() {
  if [ $# -eq 0 ] || [ "$1" = -h ] || [ "$1" = --help ] || [ "$1" = help ]; then
    usage
    [ $# -gt 0 ] || exit 2
    exit 0
  fi
  local cmd=$1
  shift
  case $cmd in
  up | exec | link | down) need_root "$cmd" "$@" ;;
  addr | list) ;;
  *) die "unknown command \`$cmd\` (see: $0)" ;;
  esac
  case $cmd in
  up) cmd_up "$@" ;;
  exec) cmd_exec "$@" ;;
  addr) cmd_addr "$@" ;;
  link) cmd_link "$@" ;;
  down) cmd_down "$@" ;;
  list) cmd_list ;;
  esac
}

main "$@"
